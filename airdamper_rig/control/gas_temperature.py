"""Observer of the tank gas temperature (pure, SI): the air mass the valve moved, and the heat exchange with
the wall identified from data.

A fill compresses the gas in the tanks (it ends warmer than the wall at T0), a vent expands it (colder); the
gas then relaxes to T0. A warm tank is a stiffer spring (model/thermal.py), so the operating point of a
transmissibility point needs the gas temperature as well as the pressure.

- **Temperature from the air mass.** The valve's mass flow (ISO 6358, :mod:`.valve_transfer`, with the
  conductance the loop learned from its transfers) is counted into the air mass m. The chambers behind the
  capillaries follow the tank pressure within milliseconds and are compressed polytropically about T0 (as
  the plant models them: dm_c = V_c dp / (n R T0)), so the tanks hold m_t = m - m_c(p) and
  T = p V_t / (R m_t). This needs no heat-exchange model: the
  wall, and the capillaries that breathe wall-temperature air into the tanks while the cam runs (which make
  the gas relax up to twice as fast), act on T only through the pressure they move.
- **Envelope.** Counting drifts when the valve model is off (a leak, a wrong conductance), so the estimate is
  kept within what physics allows (the count is projected onto it while the loop holds): |T / T0 - 1| can
  grow only by what the most the valve can have moved (at its highest conductance) does to gas without
  heat exchange, and shrinks at least as fast as the slowest wall exchange (``time_constant_max_s``, a
  bound the configuration gives: a count that is off would also skew the identified time constant). Long
  after a step the envelope, and with it the estimate, is back at T0.
- **Heat exchange identified.** The pressure moves as the valve and the heat exchange make it:
  dp/dt = dp/dt(valve) - lambda p (T - T0) / T. Per second the observer has one block of (valve pressure
  change - measured change, integral of p (T - T0) / T), weighted by how well the valve's share is known (a
  hold's blocks, and a transfer's once its conductance is learned); a least-squares fit through the blocks
  of the last ``identify_memory_s`` gives lambda, and the tanks' thermal time constant 1 / lambda with its
  std. It includes the capillaries' breathing of the running cam (an effective time constant): what
  decides how fast the operating point drifts, and what the loop's holding feedforward needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from airdamper_rig.control.pressure_safety import ValveModel
from airdamper_rig.control.valve_transfer import (
    chamber_volume_m3,
    tank_pressure_rate_pa_s,
    valve_mass_flow_kg_s,
)
from airdamper_rig.model.geometry import GAS_CONSTANT_AIR_J_PER_KG_K, check_positive
from airdamper_rig.parameters import ParameterSpec, ParameterTable

_R = GAS_CONSTANT_AIR_J_PER_KG_K
BLOCK_S = 1.0  # identification block [s]
ENVELOPE_BLOCK_S = 1.0  # the envelope grows by the net adiabatic change of each second ...
ENVELOPE_PROMPT = 1e-3  # ... or at once when that reaches this
REST_VALVE_S = 0.02  # this many valve-seconds (|opening| x time) end the rest the observer was seeded in
MIN_EXCESS = 3e-3  # |T / T0 - 1| below this says too little about the heat exchange to identify it
MIN_BLOCKS = 2  # blocks before the identified value may replace the prior ...
MAX_REL_STD = 0.1  # ... once it is known this well
FLOW_LAW_STD = 2e-3  # the valve's flow law (ISO 6358) is this uncertain beyond its conductance, relative


@dataclass(frozen=True)
class ThermalConfig:
    """The tanks' heat exchange as the observer starts with it (SI)."""

    time_constant_s: float = 40.0  # prior, until identified (PHYSICS.md: 20-60 s)
    time_constant_max_s: float = 60.0  # the slowest exchange the envelope allows
    identify_memory_s: float = 60.0  # the identification forgets blocks older than about this

    def __post_init__(self) -> None:
        for name in ("time_constant_s", "time_constant_max_s", "identify_memory_s"):
            check_positive(name, getattr(self, name))


THERMAL_PARAMETERS = ParameterTable(
    [
        ParameterSpec(
            "time_constant_s",
            "prior of the tanks' thermal time constant [s], used until it is identified from the holding "
            "valve flow after a pressure change",
            0.1,
            1e4,
            read_only=True,
        ),
        ParameterSpec(
            "time_constant_max_s",
            "slowest heat exchange of the tanks [s]: the gas temperature estimate stays within the envelope "
            "it allows",
            0.1,
            1e5,
            read_only=True,
        ),
        ParameterSpec(
            "identify_memory_s",
            "the time constant is fitted to about this much of the latest holding [s]",
            5.0,
            1e4,
            read_only=True,
        ),
    ]
)
"""The parameters of :class:`ThermalConfig` (read-only)."""


@dataclass(frozen=True)
class Relaxation:
    """The identified heat exchange: rate [1/s] and its std, from ``blocks`` of holding (0: the prior)."""

    rate_per_s: float
    std_per_s: float
    blocks: float

    @property
    def time_constant_s(self) -> float:
        return 1.0 / self.rate_per_s

    @property
    def time_constant_std_s(self) -> float:
        return self.std_per_s / self.rate_per_s**2


class GasTemperatureObserver:
    """See the module docstring. :meth:`seed` with the first trusted pressure (the gas assumed at T0), then
    :meth:`advance` per reading with the valve opening that was applied meanwhile."""

    def __init__(
        self, valve: ValveModel, config: ThermalConfig | None = None, highest_scale: float = 1.0
    ) -> None:
        self.valve = valve
        self.highest_scale = highest_scale  # the valve's conductance is at most this x nominal
        self.config = config or ThermalConfig()
        self.mass_kg = math.nan
        self.envelope = 0.0  # bound on |T / T0 - 1|
        self._pressure_pa = math.nan
        self._chamber_reference_pa = math.nan  # the chambers held p V_c / (R T0) at this pressure
        self._at_rest = False  # seeded at T0 and the valve has not moved air since
        self._pending_change = self._pending_s = 0.0  # the envelope's growth not yet added
        self._rest_valve_s = 0.0  # valve-seconds since the seed
        self._fit = _BlockFit(self.config)

    @property
    def seeded(self) -> bool:
        return math.isfinite(self.mass_kg)

    def seed(self, pressure_pa: float, temperature_ratio: float = 1.0) -> None:
        """Start from ``pressure_pa`` with the gas at ``temperature_ratio`` T / T0 (a rig at rest: 1, and
        then until the valve has moved air the air mass follows the pressure estimate as it improves)."""
        self._chamber_reference_pa = pressure_pa
        self.mass_kg = self._air_mass_kg(pressure_pa, temperature_ratio)
        self._at_rest = temperature_ratio == 1.0
        self._rest_valve_s = 0.0
        self.envelope = abs(temperature_ratio - 1.0)
        self._pressure_pa = pressure_pa

    def clear(self) -> None:
        self.mass_kg = math.nan
        self._fit = _BlockFit(self.config)

    # ---- outputs ------------------------------------------------------------------------------------------
    def temperature_ratio(self, pressure_pa: float | None = None) -> float:
        """T / T0 of the tank gas at ``pressure_pa`` (default: the latest one); 1 before seeding."""
        if not self.seeded:
            return 1.0
        p = self._pressure_pa if pressure_pa is None else pressure_pa
        return 1.0 + self._excess_within_envelope(p)

    def temperature_k(self, pressure_pa: float | None = None) -> float:
        return self.valve.temperature_k * self.temperature_ratio(pressure_pa)

    @property
    def relaxation(self) -> Relaxation:
        """The identified heat exchange (the prior until enough holding was seen)."""
        return self._fit.result()

    def cooling_rate_pa_s(self, pressure_pa: float) -> float:
        """dp/dt [Pa/s] the heat exchange gives now at constant air mass (negative while the gas is warm)."""
        ratio = self.temperature_ratio(pressure_pa)
        return -pressure_pa * (ratio - 1.0) / ratio * self.relaxation.rate_per_s

    # ---- input --------------------------------------------------------------------------------------------
    def advance(
        self,
        dt_s: float,
        pressure_pa: float,
        command: float,
        scale: float,
        *,
        scale_std: float = 0.0,
        pressure_std_pa: float = 0.0,
        holding_pressure_pa: float | None = None,
    ) -> float:
        """Account for ``dt_s`` [s] with the valve at ``command`` (conductance ``scale`` x nominal, known to
        ``scale_std``), ending at ``pressure_pa`` (known to ``pressure_std_pa``); returns the air mass counted
        [kg]. ``holding_pressure_pa``: the low-noise pressure while the loop holds (the envelope is applied
        then); None during a transfer."""
        if not self.seeded or dt_s <= 0.0:
            return 0.0
        middle = 0.5 * (self._pressure_pa + pressure_pa)  # the flow at mid-interval (exact to 2nd order)
        gas_k = self.temperature_k(middle)
        flow = valve_mass_flow_kg_s(self.valve, middle, command, scale, gas_k)
        dm = flow * dt_s
        tank_mass = self._tank_mass_kg(middle)
        most = dm * max(1.0, self.highest_scale / scale)  # the most air the valve can have moved
        self._grow_envelope(dt_s, most / tank_mass, gas_k / self.valve.temperature_k - 1.0)
        self.mass_kg += dm
        self._pressure_pa = pressure_pa
        self._rest_valve_s += abs(command) * dt_s
        self._at_rest = self._at_rest and self._rest_valve_s < REST_VALVE_S
        if self._at_rest:  # the gas is at T0 until the valve moves air: the mass from the best pressure yet
            self._chamber_reference_pa = pressure_pa
            self.mass_kg = self._air_mass_kg(holding_pressure_pa or pressure_pa, 1.0)
        elif holding_pressure_pa is not None:
            self._project_onto_envelope(holding_pressure_pa)
        ratio = self.temperature_ratio(pressure_pa)
        warm = (ratio - 1.0) / ratio  # the heat exchange's dp/dt at constant mass is -lambda p warm
        self._fit.add(
            dt_s,
            pressure_pa,
            tank_pressure_rate_pa_s(self.valve, flow, gas_k, 0.0),
            tank_pressure_rate_pa_s(self.valve, 0.0, gas_k, pressure_pa * warm),
            warm,
            scale_std / scale + FLOW_LAW_STD,
            pressure_std_pa,
        )
        return dm

    def add_mass(self, mass_kg: float) -> None:
        """Air the count missed [kg] (the valve's conductance learned better after the fact)."""
        if self.seeded:
            self.mass_kg += mass_kg

    # ---- internals ----------------------------------------------------------------------------------------
    def _air_mass_kg(self, pressure_pa: float, temperature_ratio: float) -> float:
        v = self.valve
        tanks = pressure_pa * v.tank_volume_m3 / (_R * v.temperature_k * temperature_ratio)
        return tanks + self._chamber_mass_kg(pressure_pa)

    def _chamber_mass_kg(self, pressure_pa: float) -> float:
        v = self.valve
        ref = self._chamber_reference_pa
        effective = ref + (pressure_pa - ref) / v.polytropic_index
        return effective * chamber_volume_m3(v) / (_R * v.temperature_k)

    def _tank_mass_kg(self, pressure_pa: float) -> float:
        return self.mass_kg - self._chamber_mass_kg(pressure_pa)

    def _counted_excess(self, pressure_pa: float) -> float:
        v = self.valve
        return pressure_pa * v.tank_volume_m3 / (_R * self._tank_mass_kg(pressure_pa)) / v.temperature_k - 1.0

    def _excess_within_envelope(self, pressure_pa: float) -> float:
        bound = self.envelope + abs(self._pending_change)
        return max(-bound, min(bound, self._counted_excess(pressure_pa)))

    def _grow_envelope(self, dt_s: float, relative_mass: float, excess: float) -> None:
        """The bound on |T/T0 - 1| after a valve flow of ``relative_mass`` (dm / m_t) with no heat exchange,
        and the slowest wall exchange allowed."""
        n = self.valve.polytropic_index
        if relative_mass > 0.0:  # air at T0 into gas at T: m dT = (n T0 - T) dm
            change = (n - 1.0 - excess) * relative_mass
        else:  # gas out at T: m dT = (n - 1) T dm
            change = (n - 1.0) * (1.0 + excess) * relative_mass
        self.envelope *= math.exp(-dt_s / self.config.time_constant_max_s)
        # the flows of a second are summed with their signs: a hold's small fills and vents undo each other
        # (to first order in the excess), a transfer's add up
        self._pending_change += change
        self._pending_s += dt_s
        if self._pending_s >= ENVELOPE_BLOCK_S or abs(self._pending_change) >= ENVELOPE_PROMPT:
            self.envelope += abs(self._pending_change)
            self._pending_change = self._pending_s = 0.0

    def _project_onto_envelope(self, pressure_pa: float) -> None:
        """Keep the counted mass consistent with the bounded temperature (counting errors do not persist).
        Only while holding, at the low-noise pressure: in a transfer the fast pressure estimate's own error
        would move the count."""
        counted = self._counted_excess(pressure_pa)
        bounded = self._excess_within_envelope(pressure_pa)
        if bounded != counted:
            self.mass_kg = self._air_mass_kg(pressure_pa, 1.0 + bounded)


class _BlockFit:
    """Weighted least squares of lambda through one-second blocks: y = valve pressure change - measured
    pressure change [Pa], x = integral of the pressure rate a unit heat exchange takes [Pa s] (p (T - T0) / T
    in the tanks); y = lambda x. A block's weight is 1 / var(y): the pressure estimate's noise at its two ends
    and the valve model's uncertainty times the valve's change (a transfer's block counts once the
    conductance is known, a hold's always). Older blocks are weighted down."""

    def __init__(self, config: ThermalConfig) -> None:
        self.config = config
        self._sxx = self._sxy = self._syy = self._count = 0.0
        self._block: list[float] | None = None  # [elapsed s, valve change Pa, x Pa s, first pressure Pa,
        # model relative std, first pressure var Pa^2]

    def add(
        self,
        dt_s: float,
        pressure_pa: float,
        valve_rate_pa_s: float,
        cooling_pa_s: float,
        warm: float,
        model_rel_std: float,
        pressure_std_pa: float,
    ) -> None:
        """``dt_s`` [s] ending at ``pressure_pa``: the valve's dp/dt (uncertain by ``model_rel_std``), the
        dp/dt per unit heat-exchange rate, the gas ``warm`` = (T - T0) / T."""
        if abs(warm) < MIN_EXCESS:
            self._block = None
            return
        block = self._block
        if block is None:
            self._block = [0.0, 0.0, 0.0, pressure_pa, model_rel_std, pressure_std_pa**2]
            return
        block[0] += dt_s
        block[1] += valve_rate_pa_s * dt_s
        block[2] += cooling_pa_s * dt_s
        block[4] = max(block[4], model_rel_std)
        if block[0] >= BLOCK_S:
            variance = block[5] + pressure_std_pa**2 + (block[4] * block[1]) ** 2
            self._close(block[1] - (pressure_pa - block[3]), block[2], block[0], variance)
            self._block = [0.0, 0.0, 0.0, pressure_pa, model_rel_std, pressure_std_pa**2]

    def _close(self, y: float, x: float, span_s: float, variance: float) -> None:
        keep = math.exp(-span_s / self.config.identify_memory_s)
        w = 1.0 / max(variance, 1.0)
        self._sxx = keep * self._sxx + w * x * x
        self._sxy = keep * self._sxy + w * x * y
        self._syy = keep * self._syy + w * y * y
        self._count = keep * self._count + 1.0

    def result(self) -> Relaxation:
        prior = 1.0 / self.config.time_constant_s
        if self._count < MIN_BLOCKS or self._sxx <= 0.0:
            return Relaxation(prior, math.inf, self._count)
        rate = self._sxy / self._sxx
        chi2 = max(self._syy - rate * self._sxy, 0.0)
        std = math.sqrt(max(1.0, chi2 / max(self._count - 1.0, 1.0)) / self._sxx)
        if not (rate > 0.0 and std <= MAX_REL_STD * rate):  # not seen well enough (or a leak): the prior
            return Relaxation(prior, math.inf, self._count)
        return Relaxation(rate, std, self._count)
