"""What the fill/vent valve can do to the tank gas (pure, SI): the pressure rate per unit of opening at a
pressure and gas temperature (the pressure loop's plant gain), and the valve-limited transfer between two
pressures at full opening (the loop's feedforward horizon and the physical limit a step is reported against).

The air is the two tanks (gas at temperature T, heat exchange with the wall at T0) and the two cylinder
chambers behind the capillaries (at T0; their capillary time constant is milliseconds, so they follow the tank
pressure). Filling brings supply air at T0 and compresses the gas; venting lets gas out at T. With no heat
exchange the tank pressure then moves at dp/dt = n R T_in m / (V_t + V_c T_c / T0) (T_in = T0 filling, T
venting; T_c the temperature of what the chambers take or give back). The valve's mass flow is
:meth:`ValveModel.mass_flow_kg_s` (ISO 6358, supply air at T0), with the vent's upstream gas at T instead of
T0: the sonic mass flow scales as sqrt(T0 / T).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from airdamper_rig.control.pressure_safety import ValveModel
from airdamper_rig.model.geometry import GAS_CONSTANT_AIR_J_PER_KG_K

_R = GAS_CONSTANT_AIR_J_PER_KG_K
TRANSFER_STEP_S = 0.005  # integration step of the full-opening transfer [s]
MAX_TRANSFER_S = 600.0  # a transfer the valve cannot finish in this long is reported as infinite


def valve_mass_flow_kg_s(
    valve: ValveModel, pressure_pa: float, command: float, scale: float, gas_k: float
) -> float:
    """Mass flow into the air [kg/s] for a valve ``command`` in [-1, 1] at conductance ``scale`` x nominal,
    the tank gas at ``gas_k`` [K] (the vent's upstream temperature)."""
    flow = valve.mass_flow_kg_s(pressure_pa, command, scale)
    if command < 0.0 and gas_k > 0.0:
        flow *= math.sqrt(valve.temperature_k / gas_k)
    return float(flow)


def chamber_volume_m3(valve: ValveModel) -> float:
    """Volume behind the capillaries (both cylinder chambers) [m^3]."""
    return valve.total_volume_m3 - valve.tank_volume_m3


def pressure_rate_pa_s(
    valve: ValveModel, pressure_pa: float, command: float, scale: float, gas_k: float
) -> float:
    """dp/dt [Pa/s] the valve alone gives (no heat exchange) at ``command``; positive filling."""
    flow = valve_mass_flow_kg_s(valve, pressure_pa, command, scale, gas_k)
    return tank_pressure_rate_pa_s(valve, flow, gas_k, 0.0)


def tank_pressure_rate_pa_s(valve: ValveModel, flow_kg_s: float, gas_k: float, cooling_pa_s: float) -> float:
    """dp/dt [Pa/s] of tanks and chambers for a valve flow and the tanks' heat exchange (its dp/dt at
    constant mass): the chambers take tank gas at T while the pressure rises and give back air at T0."""
    t0 = valve.temperature_k
    t_in = t0 if flow_kg_s > 0.0 else gas_k
    tanks = valve.polytropic_index * _R * t_in * flow_kg_s + valve.tank_volume_m3 * cooling_pa_s
    t_chamber = gas_k if tanks > 0.0 else t0
    return tanks / (valve.tank_volume_m3 + chamber_volume_m3(valve) * t_chamber / t0)


def plant_gain_pa_s(
    valve: ValveModel, pressure_pa: float, direction: float, scale: float, gas_k: float
) -> float:
    """|dp/dt| [Pa/s] per unit of opening in ``direction`` (> 0 fill, < 0 vent) at ``pressure_pa``: the
    valve is linear in its opening, so this is the loop's plant gain. 0 where the valve cannot move air."""
    return abs(pressure_rate_pa_s(valve, pressure_pa, 1.0 if direction > 0.0 else -1.0, scale, gas_k))


def cooling_rate_pa_s(pressure_pa: float, gas_k: float, wall_k: float, relaxation_per_s: float) -> float:
    """dp/dt [Pa/s] of the heat exchange with the wall at constant air mass: p (T0 - T) / (T tau)."""
    return pressure_pa * (wall_k - gas_k) / gas_k * relaxation_per_s


@dataclass(frozen=True)
class Transfer:
    """The valve-limited move between two pressures: full opening for ``time_s`` [s] moves ``mass_kg`` of
    air and leaves the tank gas at ``gas_k`` [K] (``time_s`` inf: the valve cannot get there)."""

    time_s: float
    mass_kg: float
    gas_k: float


def full_opening_transfer(
    valve: ValveModel,
    pressure_from_pa: float,
    pressure_to_pa: float,
    *,
    scale: float = 1.0,
    gas_k: float | None = None,
    relaxation_per_s: float = 0.0,
) -> Transfer:
    """Integrate the tank gas at full opening (fill up, vent down) from ``pressure_from_pa`` with the gas at
    ``gas_k`` (default the wall temperature) until the pressure reaches ``pressure_to_pa``; the heat exchange
    with the wall runs at ``relaxation_per_s`` (1 / the tanks' thermal time constant) meanwhile."""
    t0 = valve.temperature_k
    p, gas = float(pressure_from_pa), float(t0 if gas_k is None else gas_k)
    target = float(pressure_to_pa)
    command = 1.0 if target > p else -1.0
    t, mass = 0.0, 0.0
    h = TRANSFER_STEP_S
    while (target - p) * command > 0.0:
        if t >= MAX_TRANSFER_S:
            return Transfer(math.inf, mass, gas)
        k1 = _gas_rates(valve, p, gas, command, scale, relaxation_per_s)
        k2 = _gas_rates(valve, p + 0.5 * h * k1[0], gas + 0.5 * h * k1[1], command, scale, relaxation_per_s)
        k3 = _gas_rates(valve, p + 0.5 * h * k2[0], gas + 0.5 * h * k2[1], command, scale, relaxation_per_s)
        k4 = _gas_rates(valve, p + h * k3[0], gas + h * k3[1], command, scale, relaxation_per_s)
        dp = h * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]) / 6.0
        if dp * command <= 0.0:  # the valve cannot move the pressure further this way
            return Transfer(math.inf, mass, gas)
        fraction = min(1.0, (target - p) / dp)
        p += fraction * dp
        gas += fraction * h * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]) / 6.0
        mass += fraction * h * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2]) / 6.0
        t += fraction * h
        if fraction < 1.0:
            break
    return Transfer(t, mass, gas)


def _gas_rates(
    valve: ValveModel, p: float, gas_k: float, command: float, scale: float, relaxation_per_s: float
) -> tuple[float, float, float]:
    """(dp/dt, dT/dt, valve mass flow) of the tank gas (tanks at T, chambers at T0 following the pressure)."""
    t0 = valve.temperature_k
    flow = valve_mass_flow_kg_s(valve, p, command, scale, gas_k)
    dp = tank_pressure_rate_pa_s(valve, flow, gas_k, cooling_rate_pa_s(p, gas_k, t0, relaxation_per_s))
    to_chambers = chamber_volume_m3(valve) * dp / (valve.polytropic_index * _R * t0)
    tank_flow = flow - to_chambers
    d_gas = gas_k * (dp / p - tank_flow * _R * gas_k / (p * valve.tank_volume_m3))
    return dp, d_gas, flow


MIN_SEGMENT_SAMPLES = 10
MIN_SEGMENT_SPAN = 20.0  # a transfer teaches the scale when it moves the pressure this many noise stds
MAX_SCALE_INFORMATION = 1.0 / 0.002**2  # the stored estimate is never surer than +-0.2 %: it keeps learning
PRIOR_SCALE_STD = 0.3
MAX_SEGMENT_SAMPLES = 3000  # a longer stretch teaches from its first this many readings
MIN_NOISE_PA = 1.0  # noise floor of a stretch's residuals (a noise-free reading is not infinitely sure)


class ConductanceScale:
    """The valve's conductance as a multiple of the nominal, per direction, learned from the loop's own
    transfers. Over each stretch with the valve well open one way the readings are fitted, by least
    squares, as intercept + scale x (the pressure change the nominal valve would have made) - lambda x (the
    change a unit heat-exchange rate makes at the observed gas temperature); lambda has the heat-exchange
    identification's value as a prior, so a short transfer (little heat exchanged) teaches the scale alone
    and a long one both. The residuals' correlation from one reading to the next (the tank ripple of a
    running cam) shrinks the information to that of the independent readings. The stretch counts while it
    runs (a transfer lands with what its first part taught) and is combined with the earlier ones by
    information, within [low, high] (the safety layer's conductance range).

    Each stretch also keeps the air mass it moved at scale 1 and as counted (at the scale of the moment), so
    that the gas observer's count can be corrected to the scale the whole stretch teaches (:meth:`close`)."""

    def __init__(self, low: float, high: float) -> None:
        self.low, self.high = low, high
        self._scale = {1: 1.0, -1: 1.0}
        self._information = {1: PRIOR_SCALE_STD**-2, -1: PRIOR_SCALE_STD**-2}
        self._segment: _Segment | None = None

    def scale(self, direction: float) -> float:
        """The learned scale for filling (``direction`` > 0) or venting, the running stretch included."""
        return self._combined(1 if direction > 0.0 else -1)[0]

    def std(self, direction: float) -> float:
        """Its std [-] (relative to nominal)."""
        return float(self._combined(1 if direction > 0.0 else -1)[1] ** -0.5)

    def _combined(self, d: int) -> tuple[float, float]:
        scale, information = self._scale[d], self._information[d]
        segment = self._segment
        fit = segment.fit() if segment is not None and segment.direction == d else None
        if fit is not None:
            value, more = fit
            scale = (information * scale + more * value) / (information + more)
            information = information + more
        return min(self.high, max(self.low, scale)), information

    def add(
        self,
        direction: int,
        reading_pa: float,
        nominal_change_pa: float,
        heat_change_pa: float,
        relaxation: tuple[float, float],
        nominal_mass_kg: float,
        counted_mass_kg: float,
    ) -> float:
        """One reading [Pa] after the valve was open in ``direction`` (+1 / -1) since the previous one: the
        pressure change the nominal valve (scale 1) would have made meanwhile, the change a unit
        heat-exchange rate makes (per 1/s), the heat exchange's (rate, std) [1/s] as identified, and the air
        the nominal valve would have moved and the observer counted [kg]. Returns the mass correction of a
        stretch this one ended (:meth:`close`), else 0."""
        segment = self._segment
        correction = 0.0
        if segment is None or segment.direction != direction:
            correction = self.close()
            segment = self._segment = _Segment(direction)
        segment.add(reading_pa, nominal_change_pa, heat_change_pa, relaxation)
        segment.nominal_mass_kg += nominal_mass_kg
        segment.counted_mass_kg += counted_mass_kg
        return correction

    def close(self) -> float:
        """The stretch ended (the valve closed, turned, or the loop left its control): learn from it. Returns
        the air [kg] the stretch moved beyond what was counted for it, at the scale learned now."""
        segment = self._segment
        if segment is None:
            return 0.0
        d = segment.direction
        scale, information = self._combined(d)
        self._scale[d], self._information[d] = scale, min(information, MAX_SCALE_INFORMATION)
        self._segment = None
        return segment.nominal_mass_kg * scale - segment.counted_mass_kg


class _Segment:
    """One stretch: per reading the reading y, the cumulative nominal valve change x1 and unit heat change
    x2 [Pa]; the heat exchange's prior; the air it moved (nominal, counted)."""

    def __init__(self, direction: int) -> None:
        self.direction = direction
        self.nominal_mass_kg = self.counted_mass_kg = 0.0
        self._rows: list[tuple[float, float, float]] = []
        self._x1 = self._x2 = 0.0
        self._relaxation = (0.0, math.inf)
        self._fit: tuple[float, float] | None = None
        self._fitted = -1  # readings the cached fit is of

    def add(
        self,
        reading_pa: float,
        nominal_change_pa: float,
        heat_change_pa: float,
        relaxation: tuple[float, float],
    ) -> None:
        if len(self._rows) >= MAX_SEGMENT_SAMPLES:
            return
        self._x1 += nominal_change_pa
        self._x2 += heat_change_pa
        self._rows.append((reading_pa, self._x1, self._x2))
        self._relaxation = relaxation

    def fit(self) -> tuple[float, float] | None:
        """(scale, its information 1 / var), or None while the stretch says too little."""
        if self._fitted != len(self._rows):
            self._fit, self._fitted = _scale_fit(self._rows, *self._relaxation), len(self._rows)
        return self._fit


def _scale_fit(
    rows: list[tuple[float, float, float]], rate_per_s: float, rate_std_per_s: float
) -> tuple[float, float] | None:
    """Least squares of y = a + s x1 - lambda x2 with the prior lambda ~ N(rate, rate_std) (module
    docstring of :class:`ConductanceScale`): (s, 1 / var(s))."""
    n = len(rows)
    if n < MIN_SEGMENT_SAMPLES:
        return None
    data = np.asarray(rows)
    y, design = data[:, 0], np.column_stack([np.ones(n), data[:, 1], -data[:, 2]])
    prior_information = 0.0 if not math.isfinite(rate_std_per_s) else rate_std_per_s**-2
    if prior_information == 0.0:  # no identified heat exchange: the prior mean, held loosely
        prior_information = (0.5 * rate_per_s) ** -2 if rate_per_s > 0.0 else 0.0
    solution, residuals = _penalised_solve(design, y, rate_per_s, prior_information, 1.0)
    noise_var = max(float(residuals @ residuals) / max(n - 3, 1), MIN_NOISE_PA**2)
    solution, residuals = _penalised_solve(design, y, rate_per_s, prior_information, noise_var)
    lag1 = float(residuals[1:] @ residuals[:-1]) / max(float(residuals @ residuals), 1e-30)
    rho = min(max(lag1, 0.0), 0.99)
    independent = (1.0 - rho) / (1.0 + rho)  # of the readings, for an AR(1) residual
    information = _scale_information(design, noise_var / independent, prior_information)
    span = float(np.ptp(design[:, 1]))
    if not (information > 0.0 and span**2 * independent >= MIN_SEGMENT_SPAN**2 * noise_var):
        return None
    return float(solution[1]), information


def _penalised_solve(
    design: np.ndarray, y: np.ndarray, rate: float, prior_information: float, noise_var: float
) -> tuple[np.ndarray, np.ndarray]:
    normal = design.T @ design / noise_var
    rhs = design.T @ y / noise_var
    normal[2, 2] += prior_information
    rhs[2] += prior_information * rate
    solution = np.linalg.solve(normal + 1e-12 * np.eye(3), rhs)
    return solution, y - design @ solution


def _scale_information(design: np.ndarray, noise_var: float, prior_information: float) -> float:
    normal = design.T @ design / noise_var
    normal[2, 2] += prior_information
    try:
        covariance = np.linalg.inv(normal)
    except np.linalg.LinAlgError:
        return 0.0
    variance = float(covariance[1, 1])
    return 1.0 / variance if variance > 0.0 else 0.0
