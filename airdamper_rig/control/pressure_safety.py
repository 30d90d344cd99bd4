"""Pressure safety that does not trust the transducer: plausibility checks on every reading and a
set-membership observer that bounds the true tank pressure from the valve command (pure, SI units).

The observer keeps an interval [low_pa, high_pa] that must contain the true tank pressure. Between readings
it grows by what the fill/vent valve can do (ISO 6358 flow into the air volume, with the valve's conductance
known only to within ``conductance_range`` and the gas anywhere between isothermal and adiabatic) plus a
slow thermal/leak drift. A trusted reading narrows it to reading +/- ``tolerance_pa``. A reading outside
the interval cannot be explained by the valve and the tank: the transducer failed, the valve is stuck or the
supply is lost. The pressure loop (control/pressure_loop.py) never fills while the upper bound is at the
limit, so a failed transducer cannot drive the tank past ``pressure_max_pa``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from airdamper_rig.model.geometry import (
    ATMOSPHERIC_PRESSURE_PA,
    DEFAULT_AIR_TEMPERATURE_K,
    GAS_CONSTANT_AIR_J_PER_KG_K,
    RigGeometry,
    check_positive,
)
from airdamper_rig.model.pneumatics import (
    VALVE_CONDUCTANCE_M3_PER_S_PA,
    VALVE_CRITICAL_PRESSURE_RATIO,
    VALVE_SUPPLY_PRESSURE_PA,
    iso6358_mass_flow_kg_s,
)
from airdamper_rig.parameters import ParameterSpec, ParameterTable


@dataclass(frozen=True)
class ValveModel:
    """The fill/vent valve and the air it feeds (SI); defaults are the sim plant's (model/plant.py).

    ``tank_volume_m3`` is the volume the valve fills quickly (both tanks); ``total_volume_m3`` adds the
    cylinder chambers behind the capillaries, which follow slowly.
    """

    tank_volume_m3: float
    total_volume_m3: float
    polytropic_index: float
    supply_pressure_pa: float = VALVE_SUPPLY_PRESSURE_PA
    atmospheric_pressure_pa: float = ATMOSPHERIC_PRESSURE_PA
    fill_conductance_m3_per_s_pa: float = VALVE_CONDUCTANCE_M3_PER_S_PA
    vent_conductance_m3_per_s_pa: float = VALVE_CONDUCTANCE_M3_PER_S_PA
    critical_pressure_ratio: float = VALVE_CRITICAL_PRESSURE_RATIO
    temperature_k: float = DEFAULT_AIR_TEMPERATURE_K

    def __post_init__(self) -> None:
        for name in ("tank_volume_m3", "total_volume_m3", "supply_pressure_pa", "atmospheric_pressure_pa"):
            check_positive(name, getattr(self, name))
        check_positive("temperature_k", self.temperature_k)
        if self.total_volume_m3 < self.tank_volume_m3:
            raise ValueError("total_volume_m3 must include the tank volume")

    @classmethod
    def for_rig(cls, geometry: RigGeometry, **valve: float) -> ValveModel:
        """The valve model of a rig: two tanks, two cylinder chambers, plus the valve settings given."""
        tanks = 2.0 * geometry.tank_volume_m3
        return cls(
            tank_volume_m3=tanks,
            total_volume_m3=tanks + 2.0 * geometry.cylinder_volume_m3,
            polytropic_index=geometry.polytropic_index,
            **valve,
        )

    def mass_flow_kg_s(self, pressure_pa: float, command: float, conductance_scale: float) -> float:
        """Mass flow into the air [kg/s] for a valve ``command`` in [-1, 1] (negative = venting)."""
        t0 = self.temperature_k
        if command > 0.0:
            c = command * conductance_scale * self.fill_conductance_m3_per_s_pa
            return iso6358_mass_flow_kg_s(
                self.supply_pressure_pa, pressure_pa, t0, t0, c, self.critical_pressure_ratio
            )
        if command < 0.0:
            c = -command * conductance_scale * self.vent_conductance_m3_per_s_pa
            return -iso6358_mass_flow_kg_s(
                pressure_pa, self.atmospheric_pressure_pa, t0, t0, c, self.critical_pressure_ratio
            )
        return 0.0

    def pressure_rate_bounds_pa_s(
        self, pressure_pa: float, command: float, conductance_range: tuple[float, float]
    ) -> tuple[float, float]:
        """(slowest, fastest) dp/dt [Pa/s] the valve can give at ``pressure_pa``.

        Fastest: largest conductance, adiabatic inflow (dp/dt = n R T0 m / V) into the tanks alone.
        Slowest: smallest conductance, isothermal, into tanks and chambers. Swapped when venting.
        """
        low_scale, high_scale = conductance_range
        rt = GAS_CONSTANT_AIR_J_PER_KG_K * self.temperature_k
        fast = self.polytropic_index * rt * self.mass_flow_kg_s(pressure_pa, command, high_scale)
        slow = rt * self.mass_flow_kg_s(pressure_pa, command, low_scale)
        fast /= self.tank_volume_m3
        slow /= self.total_volume_m3
        return (min(slow, fast), max(slow, fast))


VALVE_PARAMETERS = ParameterTable(
    [
        ParameterSpec("supply_pressure_pa", "fill valve supply [Pa abs]", 1.1e5, 2e6, read_only=True),
        ParameterSpec("atmospheric_pressure_pa", "vent side [Pa abs]", 5e4, 1.2e5, read_only=True),
        ParameterSpec(
            "fill_conductance_m3_per_s_pa",
            "nominal ISO 6358 sonic conductance of the fill path [m^3/(s Pa)] (1e-8 = 1 dm^3/(s bar))",
            1e-12,
            1e-7,
            read_only=True,
        ),
        ParameterSpec(
            "vent_conductance_m3_per_s_pa",
            "nominal ISO 6358 sonic conductance of the vent path [m^3/(s Pa)]",
            1e-12,
            1e-7,
            read_only=True,
        ),
        ParameterSpec("critical_pressure_ratio", "ISO 6358 critical ratio b [-]", 0.0, 0.99, read_only=True),
        ParameterSpec(
            "air_temperature_k",
            "supply air temperature [K]",
            200.0,
            400.0,
            read_only=True,
            fields=("temperature_k",),
        ),
    ]
)
"""The valve constants of :class:`ValveModel` a node sets (read-only; the volumes come from the geometry)."""


@dataclass(frozen=True)
class SafetyLimits:
    """What the safety layer allows (SI). See the module docstring for the observer's terms."""

    pressure_max_pa: float = 6.0e5  # never filled beyond (by reading or by the valve model), vented above
    plausible_min_pa: float = 5.0e4  # a vented tank sits at atmosphere: a reading below this is a failure
    tolerance_pa: float = 1.0e4  # |reading - true tank pressure| of a healthy transducer (noise + ripple)
    conductance_low_scale: float = 0.5  # the valve's true conductance is at least this x nominal ...
    conductance_high_scale: float = 2.0  # ... and at most this x nominal
    drift_pa_per_s: float = 1.0e3  # thermal relaxation and leaks with the valve closed
    frozen_s: float = 1.5  # a reading that does not change at all for this long is frozen (0: off)
    frozen_change_pa: float = 2.0e3  # ... or while the valve certainly moved the pressure this much (0: off)
    max_fill_valve_s: float = 30.0  # integral of the fill command without reaching the setpoint (0: off)
    board_watchdog_s: float = 1.04  # the board keeps the last opening this long after the host dies (0: off)

    def __post_init__(self) -> None:
        check_positive("pressure_max_pa", self.pressure_max_pa)
        check_positive("tolerance_pa", self.tolerance_pa)
        if not 0.0 < self.conductance_low_scale <= 1.0 <= self.conductance_high_scale:
            raise ValueError(
                "conductance scales must satisfy 0 < conductance_low_scale <= 1 <= conductance_high_scale, "
                f"got {self.conductance_low_scale}, {self.conductance_high_scale}"
            )
        for name in (
            "plausible_min_pa",
            "drift_pa_per_s",
            "frozen_s",
            "frozen_change_pa",
            "max_fill_valve_s",
            "board_watchdog_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if self.plausible_min_pa >= self.pressure_max_pa:
            raise ValueError("plausible_min_pa must be below pressure_max_pa")

    @property
    def conductance_range(self) -> tuple[float, float]:
        return (self.conductance_low_scale, self.conductance_high_scale)


SAFETY_PARAMETERS = ParameterTable(
    [
        ParameterSpec(
            "pressure_max_pa",
            "safety limit [Pa abs]: never filled beyond (by reading or by the valve model), vented above",
            1e4,
            2e6,
            read_only=True,
        ),
        ParameterSpec(
            "plausible_min_pa",
            "a reading below this is a failed transducer [Pa abs]",
            0.0,
            2e6,
            read_only=True,
        ),
        ParameterSpec(
            "sensor_tolerance_pa",
            "largest |reading - true tank pressure| of a healthy transducer, noise and ripple included [Pa]",
            1.0,
            1e6,
            read_only=True,
            fields=("tolerance_pa",),
        ),
        ParameterSpec(
            "conductance_low_scale",
            "the real valve's conductance is at least this x nominal [-]",
            0.01,
            1.0,
            read_only=True,
        ),
        ParameterSpec(
            "conductance_high_scale",
            "the real valve's conductance is at most this x nominal [-]",
            1.0,
            100.0,
            read_only=True,
        ),
        ParameterSpec(
            "drift_pa_per_s", "thermal and leak drift with the valve closed [Pa/s]", 0.0, 1e6, read_only=True
        ),
        ParameterSpec(
            "frozen_s",
            "an unchanged reading for this long is a frozen transducer [s] (0: off)",
            0.0,
            600.0,
            read_only=True,
        ),
        ParameterSpec(
            "frozen_change_pa",
            "... or while the valve certainly moved the pressure this much [Pa] (0: off)",
            0.0,
            1e6,
            read_only=True,
        ),
        ParameterSpec(
            "max_fill_valve_s",
            "fill budget: integral of the fill command without reaching the setpoint [s] (0: off)",
            0.0,
            1e4,
            read_only=True,
        ),
        ParameterSpec(
            "board_watchdog_s",
            "the pressure board closes the valve this long after the last command [s] (firmware: 1 s, "
            "checked every 32.8 ms): a fill is never opened wider than the headroom to pressure_max_pa "
            "survives for this long plus the loop delay (0: off)",
            0.0,
            600.0,
            read_only=True,
        ),
    ]
)
"""The parameters of :class:`SafetyLimits` (read-only hardware and safety constants)."""


MAX_PREDICTION_STEP_S = 0.05  # sub-step of the interval propagation (the rates change with pressure)


class TankPressureBounds:
    """Set-membership observer: an interval that contains the true tank pressure (module docstring)."""

    def __init__(self, valve: ValveModel, limits: SafetyLimits) -> None:
        self.valve = valve
        self.limits = limits
        self.low_pa = math.nan
        self.high_pa = math.nan

    @property
    def seeded(self) -> bool:
        return math.isfinite(self.low_pa)

    def clear(self) -> None:
        """Forget the interval (the next trusted reading seeds it again)."""
        self.low_pa = self.high_pa = math.nan

    def seed(self, reading_pa: float) -> None:
        tol = self.limits.tolerance_pa
        self.low_pa, self.high_pa = reading_pa - tol, reading_pa + tol

    def predict(self, dt_s: float, commands: tuple[float, ...]) -> float:
        """Grow the interval over ``dt_s`` [s] during which the valve held any of ``commands``; return how
        far [Pa] the true pressure certainly moved, signed (+ up): the slowest valve rate beyond the drift
        when every one of ``commands`` moves it the same way (a transfer's openings change at every reading,
        its direction does not), else 0."""
        if not self.seeded or dt_s <= 0.0:
            return 0.0
        span = self.limits.conductance_range
        drift = self.limits.drift_pa_per_s
        remaining, moved = dt_s, 0.0
        while remaining > 0.0:
            h = min(remaining, MAX_PREDICTION_STEP_S)
            low = [self.valve.pressure_rate_bounds_pa_s(self.low_pa, c, span) for c in commands]
            high = [self.valve.pressure_rate_bounds_pa_s(self.high_pa, c, span) for c in commands]
            self.low_pa = max(0.0, self.low_pa + (min(r[0] for r in low) - drift) * h)
            self.high_pa += (max(r[1] for r in high) + drift) * h
            moved += _certain_rate_pa_s(low, drift) * h
            remaining -= h
        return moved

    def explains(self, reading_pa: float) -> bool:
        """True when a healthy transducer could read ``reading_pa`` for a pressure inside the interval."""
        tol = self.limits.tolerance_pa
        return self.low_pa - tol <= reading_pa <= self.high_pa + tol

    def correct(self, reading_pa: float) -> None:
        """Narrow the interval with a trusted reading."""
        tol = self.limits.tolerance_pa
        self.low_pa = max(self.low_pa, reading_pa - tol)
        self.high_pa = min(self.high_pa, reading_pa + tol)

    def fill_allowed(self) -> bool:
        """False once the true pressure may have reached ``pressure_max_pa``: then no more filling."""
        return self.seeded and self.high_pa < self.limits.pressure_max_pa


def _certain_rate_pa_s(rates: list[tuple[float, float]], drift_pa_s: float) -> float:
    """The dp/dt [Pa/s] certain under every command whose (slowest, fastest) rates are ``rates``, beyond
    the drift: signed, 0 unless every command moves the pressure the same way."""
    certain = [min(abs(slow), abs(fast)) if slow * fast > 0.0 else 0.0 for slow, fast in rates]
    directions = {math.copysign(1.0, slow) for slow, _ in rates}
    if not certain or min(certain) <= drift_pa_s or len(directions) != 1:
        return 0.0
    return directions.pop() * (min(certain) - drift_pa_s)


class FrozenReading:
    """Flags a reading that has not changed at all for ``frozen_s`` of sample time, or while the pressure
    certainly moved by ``frozen_change_pa`` (a healthy transducer changes by at least a count; the movement
    is the one certain under every command in effect, :meth:`TankPressureBounds.predict`, so a transfer
    whose openings change at every reading counts too). A frozen voltage that still dithers by an ADC count
    is not caught here (judging the readings' spread against the certain movement caught it, but raised a
    false fault on a loaded machine whose controller lagged its plant: not shipped). Only readings that keep
    coming are judged: a stamp gap longer than ``max_gap_s`` starts the stretch again (two readings seconds
    apart that round to the same ADC count say nothing of the transducer; a loaded graph's start-up gap once
    latched a false fault so)."""

    def __init__(self, frozen_s: float, frozen_change_pa: float, max_gap_s: float = math.inf) -> None:
        self.frozen_s = frozen_s
        self.frozen_change_pa = frozen_change_pa
        self.max_gap_s = max_gap_s
        self._value: float | None = None
        self._since_s = 0.0
        self._last_s = -math.inf
        self._moved_pa = 0.0

    def reset(self) -> None:
        self._value = None

    def update(self, stamp_s: float, reading_pa: float, moved_pa: float) -> str:
        """Account for a reading after the pressure certainly moved ``moved_pa`` (signed): why it is frozen,
        or ''."""
        gap = not stamp_s - self._last_s <= self.max_gap_s
        self._last_s = stamp_s
        if reading_pa != self._value or gap:
            self._value, self._since_s, self._moved_pa = reading_pa, stamp_s, 0.0
            return ""
        self._moved_pa += abs(moved_pa)
        constant_s = stamp_s - self._since_s
        if self.frozen_change_pa > 0.0 and self._moved_pa >= self.frozen_change_pa:
            return (
                f"transducer reading frozen at {reading_pa:.6g} Pa while the valve moved the pressure by at "
                f"least {self._moved_pa:.3g} Pa"
            )
        if self.frozen_s > 0.0 and constant_s >= self.frozen_s:
            return f"transducer reading frozen at {reading_pa:.6g} Pa for {constant_s:.1f} s"
        return ""
