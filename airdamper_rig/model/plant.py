"""The rig's plant ODE (pure, no ROS): sprung mass, cam, chamber/tank pressures, valves, thermal relaxation.

State vector (SI, indices below): x1 [m], v1 [m/s], p_c1, p_c2 (chambers), p_t1, p_t2 (tanks) [Pa abs],
T_t1, T_t2 (tank gas) [K], cam angle [rad], cam speed [rad/s], y [m] (Maxwell internal node, paper model).

``physical`` (default, PHYSICS.md "Physical model"): z = x1 - u, V_c1,2 = v_c -/+ s z, capillary mass flow
m_i = c_r (p_ci^2 - p_ti^2) / (2 R T0) from chamber i to tank i, polytropic chambers
p_ci' = n (R T0 m_in - p_ci V_ci') / V_ci, tanks with an energy balance (adiabatic index n, heat exchange with
the wall at ``thermal_time_constant_s``; 0 = tanks polytropic at T0), one proportional fill/vent valve
whose ISO 6358 conductance is split equally between the two tank ports, and
m1 x1'' = -k1 z - c1 z' - s (p_c1 - p_c2).
``paper``: the paper's Maxwell element (k_a(p) in series with c_a) on the mass; the air is one lumped volume
(both chambers and tanks at one pressure, all four pressure states equal) that the valve fills and vents.
Cam: speed follows the commanded speed with a first-order lag; base u = U sin(angle).

Integration: LSODA (scipy ``odeint``, stiff/non-stiff switching) over each chunk of constant inputs, with its
dense output evaluated at the requested sample instants; inputs change only at chunk boundaries.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import odeint

from airdamper_rig.model.damper import dashpot_n_s_per_m, spring_per_pi_over_nt_m
from airdamper_rig.model.geometry import (
    ATMOSPHERIC_PRESSURE_PA,
    DEFAULT_AIR_TEMPERATURE_K,
    DEFAULT_GEOMETRY,
    GAS_CONSTANT_AIR_J_PER_KG_K,
    RigGeometry,
    check_non_negative,
    check_positive,
)
from airdamper_rig.model.pneumatics import (
    DM3_PER_S_BAR_IN_SI,
    capillary_mass_flow_kg_s,
    iso6358_mass_flow_kg_s,
)
from airdamper_rig.parameters import ParameterSpec, ParameterTable

X1, V1, PC1, PC2, PT1, PT2, TT1, TT2, ANGLE, OMEGA, Y = range(11)
STATE_NAMES = (
    "sprung_mass",
    "sprung_mass_velocity",
    "chamber_1_pressure",
    "chamber_2_pressure",
    "tank_1_pressure",
    "tank_2_pressure",
    "tank_1_temperature",
    "tank_2_temperature",
    "cam_angle",
    "cam_speed",
    "maxwell_node",
)
MODELS = ("physical", "paper")
STALL_TIME_CONSTANT_S = 0.02
TIME_RESOLUTION_S = 1e-9  # sample instants closer than this are one instant
_R = GAS_CONSTANT_AIR_J_PER_KG_K


@dataclass(frozen=True)
class PlantConfig:
    """Everything the plant ODE needs besides its state (SI units)."""

    geometry: RigGeometry = DEFAULT_GEOMETRY
    model: str = "physical"
    eccentricity_m: float = 1.5e-3
    motor_time_constant_s: float = 0.3
    supply_pressure_pa: float = 7.0e5
    atmospheric_pressure_pa: float = ATMOSPHERIC_PRESSURE_PA
    air_temperature_k: float = DEFAULT_AIR_TEMPERATURE_K
    fill_conductance_m3_per_s_pa: float = 0.1 * DM3_PER_S_BAR_IN_SI
    vent_conductance_m3_per_s_pa: float = 0.1 * DM3_PER_S_BAR_IN_SI
    critical_pressure_ratio: float = 0.3
    thermal_time_constant_s: float = 40.0
    rtol: float = 1.0e-8

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {self.model!r}")
        for name in ("eccentricity_m", "motor_time_constant_s", "supply_pressure_pa", "air_temperature_k"):
            check_positive(name, getattr(self, name))
        check_positive("atmospheric_pressure_pa", self.atmospheric_pressure_pa)
        for name in (
            "fill_conductance_m3_per_s_pa",
            "vent_conductance_m3_per_s_pa",
            "thermal_time_constant_s",
        ):
            check_non_negative(name, getattr(self, name))
        if not 0.0 <= self.critical_pressure_ratio < 1.0:
            raise ValueError(
                f"critical_pressure_ratio must be in [0, 1), got {self.critical_pressure_ratio!r}"
            )
        if not 0.0 < self.rtol < 1.0e-2:
            raise ValueError(f"rtol must be in (0, 1e-2), got {self.rtol!r}")


PLANT_PARAMETERS = ParameterTable(
    ParameterSpec(name, description, minimum, maximum, read_only=True)
    for name, description, minimum, maximum in (
        ("eccentricity_m", "cam eccentricity U [m]", 1e-6, 0.02),
        ("motor_time_constant_s", "cam motor speed lag [s]", 0.001, 10.0),
        ("supply_pressure_pa", "fill valve supply [Pa abs]", 1.1e5, 1.0e6),
        ("atmospheric_pressure_pa", "vent side [Pa abs]", 5e4, 1.2e5),
        ("air_temperature_k", "air, wall and supply temperature [K]", 200.0, 400.0),
        (
            "fill_conductance_m3_per_s_pa",
            "ISO 6358 sonic conductance C of the fill path [m^3/(s Pa)] (1e-8 = 1 dm^3/(s bar))",
            0.0,
            1e-7,
        ),
        (
            "vent_conductance_m3_per_s_pa",
            "ISO 6358 sonic conductance C of the vent path [m^3/(s Pa)]",
            0.0,
            1e-7,
        ),
        ("critical_pressure_ratio", "ISO 6358 critical ratio b [-]", 0.0, 0.99),
        ("thermal_time_constant_s", "tank heat exchange time constant [s] (0 = tanks at T0)", 0.0, 1e4),
    )
) + ParameterTable([ParameterSpec("model", f"plant model: {' | '.join(MODELS)}", read_only=True)])
"""The sim plant's parameters of PlantConfig (the geometry is GEOMETRY_PARAMETERS, shared by every node)."""


@dataclass(frozen=True)
class PlantInputs:
    """Inputs held constant over one integration chunk."""

    cam_speed_command_rad_s: float = 0.0
    valve_command: float = 0.0  # -1 full vent .. +1 full fill
    motor_stalled: bool = False


@dataclass
class _Constants:
    """Derived constants, precomputed once for the right-hand side (plain floats for speed)."""

    m1: float
    k1: float
    c1: float
    s: float
    v_c: float
    v_t: float
    n: float
    c_r: float
    c_a: float
    k_a_per_p: float
    t0: float
    p_supply: float
    p_atm: float
    c_fill_port: float
    c_vent_port: float
    b: float
    tau_th: float
    tau_m: float
    ecc: float
    paper: bool
    atol: list[float] = field(default_factory=list)


def _constants(cfg: PlantConfig) -> _Constants:
    g = cfg.geometry
    return _Constants(
        m1=g.sprung_mass_kg,
        k1=g.spring_rate_n_per_m,
        c1=g.system_damping_n_s_per_m,
        s=g.piston_area_m2,
        v_c=g.cylinder_volume_m3,
        v_t=g.tank_volume_m3,
        n=g.polytropic_index,
        c_r=g.capillary_conductance_m3_per_pa_s,
        c_a=dashpot_n_s_per_m(g),
        k_a_per_p=spring_per_pi_over_nt_m(g) / g.tank_volume_ratio,
        t0=cfg.air_temperature_k,
        p_supply=cfg.supply_pressure_pa,
        p_atm=cfg.atmospheric_pressure_pa,
        c_fill_port=0.5 * cfg.fill_conductance_m3_per_s_pa,
        c_vent_port=0.5 * cfg.vent_conductance_m3_per_s_pa,
        b=cfg.critical_pressure_ratio,
        tau_th=cfg.thermal_time_constant_s,
        tau_m=cfg.motor_time_constant_s,
        ecc=cfg.eccentricity_m,
        paper=cfg.model == "paper",
        atol=[1e-12, 1e-10, 1e-4, 1e-4, 1e-4, 1e-4, 1e-7, 1e-7, 1e-10, 1e-9, 1e-12],
    )


def _valve_flow(c: _Constants, p_t: float, t_t: float, command: float) -> float:
    """Mass flow [kg/s] into one tank port: fill from supply (command > 0) or vent to atmosphere (< 0)."""
    if command > 0.0:
        return iso6358_mass_flow_kg_s(c.p_supply, p_t, c.t0, t_t, command * c.c_fill_port, c.b)
    if command < 0.0:
        return -iso6358_mass_flow_kg_s(p_t, c.p_atm, t_t, c.t0, -command * c.c_vent_port, c.b)
    return 0.0


def _tank_rates(
    c: _Constants, p: float, t: float, volume: float, m_pipe: float, m_valve: float
) -> tuple[float, float]:
    """(dp/dt, dT/dt) of a tank; inflows [kg/s] from pipe and valve arrive at T0, outflows leave at T."""
    if c.tau_th <= 0.0:
        return c.n * _R * c.t0 * (m_pipe + m_valve) / volume, 0.0
    enthalpy = m_pipe * (c.t0 if m_pipe > 0.0 else t) + m_valve * (c.t0 if m_valve > 0.0 else t)
    dp = c.n * _R * enthalpy / volume + p / t * (c.t0 - t) / c.tau_th
    return dp, t * (dp / p - (m_pipe + m_valve) * _R * t / (p * volume))


def _cam_rates(c: _Constants, omega: float, inputs: PlantInputs) -> float:
    if inputs.motor_stalled:
        return -omega / STALL_TIME_CONSTANT_S
    return (inputs.cam_speed_command_rad_s - omega) / c.tau_m


def _rhs_physical(y: list[float], c: _Constants, inputs: PlantInputs) -> list[float]:
    x1, v1, pc1, pc2, pt1, pt2, tt1, tt2, angle, omega, _ = y
    u = c.ecc * math.sin(angle)
    du = c.ecc * math.cos(angle) * omega
    z, dz = x1 - u, v1 - du
    vc1, vc2 = c.v_c - c.s * z, c.v_c + c.s * z
    m1 = capillary_mass_flow_kg_s(pc1, pt1, c.c_r, c.t0)
    m2 = capillary_mass_flow_kg_s(pc2, pt2, c.c_r, c.t0)
    dpc1 = c.n * (-_R * c.t0 * m1 + pc1 * c.s * dz) / vc1
    dpc2 = c.n * (-_R * c.t0 * m2 - pc2 * c.s * dz) / vc2
    valve = inputs.valve_command
    dpt1, dtt1 = _tank_rates(c, pt1, tt1, c.v_t, m1, _valve_flow(c, pt1, tt1, valve))
    dpt2, dtt2 = _tank_rates(c, pt2, tt2, c.v_t, m2, _valve_flow(c, pt2, tt2, valve))
    a1 = (-c.k1 * z - c.c1 * dz - c.s * (pc1 - pc2)) / c.m1
    return [v1, a1, dpc1, dpc2, dpt1, dpt2, dtt1, dtt2, omega, _cam_rates(c, omega, inputs), 0.0]


def _rhs_paper(y: list[float], c: _Constants, inputs: PlantInputs) -> list[float]:
    x1, v1, _, _, p, _, t, _, angle, omega, node = y
    u = c.ecc * math.sin(angle)
    du = c.ecc * math.cos(angle) * omega
    k_a = c.k_a_per_p * p
    force = k_a * (node - u)  # = c_a (x1' - y'), transmitted by the Maxwell element
    dnode = v1 - force / c.c_a
    valve = 2.0 * _valve_flow(c, p, t, inputs.valve_command)
    dp, dt = _tank_rates(c, p, t, 2.0 * (c.v_c + c.v_t), 0.0, valve)
    a1 = (-c.k1 * (x1 - u) - c.c1 * (v1 - du) - force) / c.m1
    return [v1, a1, dp, dp, dp, dp, dt, dt, omega, _cam_rates(c, omega, inputs), dnode]


class Plant:
    """Integrates the plant from its current state; deterministic (no randomness inside)."""

    def __init__(self, config: PlantConfig, initial_pressure_pa: float = 2.0e5) -> None:
        check_positive("initial_pressure_pa", initial_pressure_pa)
        self.config = config
        self._c = _constants(config)
        self._rhs = _rhs_paper if self._c.paper else _rhs_physical
        t0 = config.air_temperature_k
        p = float(initial_pressure_pa)
        self.state = np.array([0.0, 0.0, p, p, p, p, t0, t0, 0.0, 0.0, 0.0])
        self.t_s = 0.0

    def derivative(self, state: Sequence[float], inputs: PlantInputs) -> np.ndarray:
        """Time derivative of ``state`` for ``inputs`` (the ODE right-hand side)."""
        return np.asarray(self._rhs(list(state), self._c, inputs))

    def set_cam_speed(self, speed_rad_s: float) -> None:
        """Put the cam at a speed instantly (tests and steady-state experiments)."""
        self.state[OMEGA] = float(speed_rad_s)

    def advance(
        self, t_end_s: float, inputs: PlantInputs, sample_times_s: Sequence[float] | np.ndarray = ()
    ) -> np.ndarray:
        """Integrate to ``t_end_s`` with constant ``inputs``; return the states at ``sample_times_s`` (rows).

        Sample times must be sorted and within (t_s, t_end_s]; the result has shape (len(samples), 11).
        """
        samples = np.asarray(sample_times_s, dtype=float)
        if t_end_s < self.t_s:
            raise ValueError(f"t_end_s ({t_end_s}) is before the plant time ({self.t_s})")
        if samples.size and (samples[0] < self.t_s or samples[-1] > t_end_s or np.any(np.diff(samples) < 0)):
            raise ValueError("sample_times_s must be sorted and within [t_s, t_end_s]")
        times = np.concatenate(([self.t_s], samples, [t_end_s]))
        distinct = np.concatenate(([True], np.diff(times) > TIME_RESOLUTION_S))
        group = np.cumsum(distinct) - 1  # instants closer than the resolution share one state
        if group[-1] == 0:
            self.t_s = float(t_end_s)
            return np.tile(self.state, (samples.size, 1))
        result, info = odeint(
            self._odeint_rhs,
            self.state,
            times[distinct],
            args=(inputs,),
            tfirst=True,
            rtol=self.config.rtol,
            atol=self._c.atol,
            full_output=True,
            mxstep=100000,
        )
        if info["message"] != "Integration successful.":
            raise RuntimeError(f"plant integration failed at t = {self.t_s:.6f} s: {info['message']}")
        self.state = result[-1].copy()
        self.state[ANGLE] = math.fmod(self.state[ANGLE], 2.0 * math.pi)
        self.t_s = float(t_end_s)
        return np.asarray(result[group[1:-1]])

    def _odeint_rhs(self, _t: float, y: np.ndarray, inputs: PlantInputs) -> list[float]:
        return self._rhs(y.tolist(), self._c, inputs)

    def base_position_m(self, states: np.ndarray) -> np.ndarray:
        """u = U sin(angle) [m] for state rows."""
        return np.asarray(self._c.ecc * np.sin(np.asarray(states)[..., ANGLE]))

    def base_velocity_m_s(self, states: np.ndarray) -> np.ndarray:
        """u' = U cos(angle) omega [m/s] for state rows."""
        s = np.asarray(states)
        return np.asarray(self._c.ecc * np.cos(s[..., ANGLE]) * s[..., OMEGA])

    def operating_pressure_pa(self, states: np.ndarray | None = None) -> np.ndarray:
        """Static operating pressure pi [Pa abs]: mean of the two tank pressures (what the theory uses)."""
        s = self.state if states is None else np.asarray(states)
        return np.asarray(0.5 * (s[..., PT1] + s[..., PT2]))


def steady_state_frf(
    config: PlantConfig, frequency_ratio: float, pressure_pa: float, settle_s: float = 15.0, cycles: int = 10
) -> complex:
    """X1/U of the plant at one frequency ratio: least-squares fit of the fundamental over ``cycles`` cycles
    after ``settle_s`` of settling (1 ms samples). Compare with model.frf at the same operating point."""
    plant = Plant(config, pressure_pa)
    w = frequency_ratio * config.geometry.natural_frequency_rad_s
    plant.set_cam_speed(w)
    inputs = PlantInputs(cam_speed_command_rad_s=w)
    plant.advance(settle_s, inputs)
    t = settle_s + np.arange(0.0, cycles * 2 * math.pi / w, 1e-3)
    states = plant.advance(t[-1], inputs, t)
    basis = np.column_stack([np.cos(w * t), np.sin(w * t), np.ones_like(t)])
    cu = np.linalg.lstsq(basis, plant.base_position_m(states), rcond=None)[0]
    cx = np.linalg.lstsq(basis, states[:, X1], rcond=None)[0]
    return complex(cx[0], -cx[1]) / complex(cu[0], -cu[1])
