"""The rig's plant ODE (pure, no ROS): sprung mass, cam, chamber/tank pressures, valves, thermal relaxation.

State vector (SI; indices X1 ... IA, defined with the compiled core and re-exported here): x1 [m], v1 [m/s],
p_c1, p_c2 (chambers), p_t1, p_t2 (tanks) [Pa abs], T_t1, T_t2 (tank gas) [K], cam angle [rad], cam speed
[rad/s], y [m] (Maxwell internal node, paper model), cam motor armature current [A].

``physical`` (default, PHYSICS.md "Physical model"): z = x1 - u, V_c1,2 = v_c -/+ s z, capillary mass flow
m_i = c_r (p_ci^2 - p_ti^2) / (2 R T0) from chamber i to tank i, polytropic chambers
p_ci' = n (R T0 m_in - p_ci V_ci') / V_ci, tanks with an energy balance (adiabatic index n, heat exchange with
the wall at ``thermal_time_constant_s``; 0 = tanks polytropic at T0), one proportional fill/vent valve
whose ISO 6358 conductance is split equally between the two tank ports, and
m1 x1'' = -k1 z - c1 z' - s (p_c1 - p_c2).
``paper``: the paper's Maxwell element (k_a(p) in series with c_a) on the mass; the air is one lumped volume
(both chambers and tanks at one pressure, all four pressure states equal) that the valve fills and vents.
Cam: base u = U sin(angle). Its speed follows the commanded speed with a first-order lag (an ideal
speed-controlled drive: the emulated board), or, when a board drives the H-bridge (``bridge_duty``: the cam
motor firmware), the DC gearmotor of model/motor.py turns it against the load of the base (armature current
state ``armature_current`` [A]).

Integration (``integrator``): ``dopri5`` (default) is an adaptive Dormand-Prince 5(4) scheme compiled with
numba (``model/plant_kernel.py``): one call per chunk, the step size carried from chunk to chunk (an input
change costs no restart), the local error held below ``rtol`` / ``atol`` per step, and the states at the
sample instants taken from its 4th-order continuous extension. Where the plant is too stiff for an explicit
scheme (a step budget per plant second runs out, e.g. a far larger capillary), that chunk and the next
second are integrated with LSODA. ``lsoda`` (scipy ``odeint``, stiff/non-stiff switching, dense output at
the sample instants) is the reference that every fast-path test compares against. Both integrate the same
compiled right-hand side; inputs change only at chunk boundaries.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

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
from airdamper_rig.model.motor import CAM_MOTOR_PARAMETERS, CamMotorConfig
from airdamper_rig.model.plant_kernel import ANGLE as ANGLE
from airdamper_rig.model.plant_kernel import (
    BAD_SAMPLES,
    C_B,
    C_B_VISC,
    C_BASE_MASS,
    C_C1,
    C_CA,
    C_CR,
    C_ECC,
    C_FILL_PORT,
    C_GEAR,
    C_GEAR_EFF,
    C_J_SHAFT,
    C_K1,
    C_KA_PER_P,
    C_M1,
    C_MOTOR_K,
    C_MOTOR_L,
    C_MOTOR_R,
    C_MOTOR_V,
    C_N,
    C_P_ATM,
    C_P_SUPPLY,
    C_PAPER,
    C_S,
    C_T0,
    C_T_COULOMB,
    C_TAU_M,
    C_TAU_TH,
    C_VC,
    C_VENT_PORT,
    C_VT,
    N_CONSTANTS,
    N_INPUTS,
    N_STATES,
    OK,
    U_BRIDGE,
    U_CAM,
    U_DUTY,
    U_STALLED,
    U_VALVE,
    WORK_ROWS,
    dopri5_advance,
    rhs,
)
from airdamper_rig.model.plant_kernel import IA as IA
from airdamper_rig.model.plant_kernel import OMEGA as OMEGA
from airdamper_rig.model.plant_kernel import PC1 as PC1
from airdamper_rig.model.plant_kernel import PC2 as PC2
from airdamper_rig.model.plant_kernel import PT1 as PT1
from airdamper_rig.model.plant_kernel import PT2 as PT2
from airdamper_rig.model.plant_kernel import TT1 as TT1
from airdamper_rig.model.plant_kernel import TT2 as TT2
from airdamper_rig.model.plant_kernel import V1 as V1
from airdamper_rig.model.plant_kernel import X1 as X1
from airdamper_rig.model.plant_kernel import Y as Y
from airdamper_rig.model.pneumatics import (
    VALVE_CONDUCTANCE_M3_PER_S_PA,
    VALVE_CRITICAL_PRESSURE_RATIO,
    VALVE_SUPPLY_PRESSURE_PA,
)
from airdamper_rig.parameters import ParameterSpec, ParameterTable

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
    "armature_current",
)
MODELS = ("physical", "paper")
INTEGRATORS = ("dopri5", "lsoda")
TIME_RESOLUTION_S = 1e-9  # LSODA: sample instants closer than this are one instant
# per state, SI
ABSOLUTE_TOLERANCES = (1e-12, 1e-10, 1e-4, 1e-4, 1e-4, 1e-4, 1e-7, 1e-7, 1e-10, 1e-9, 1e-12, 1e-7)
MAX_STEPS_PER_S = 50_000  # dopri5 step budget per plant second (plus 100 per chunk); beyond it: LSODA
STIFF_RETRY_S = 1.0  # after a fallback, LSODA integrates this much plant time before dopri5 tries again
_R = GAS_CONSTANT_AIR_J_PER_KG_K


@dataclass(frozen=True)
class PlantConfig:
    """Everything the plant ODE needs besides its state (SI units)."""

    geometry: RigGeometry = DEFAULT_GEOMETRY
    model: str = "physical"
    eccentricity_m: float = 1.5e-3
    motor_time_constant_s: float = 0.3  # the emulated board's speed-controlled drive
    cam_motor: CamMotorConfig = field(default_factory=CamMotorConfig)  # the drive the firmware board runs
    supply_pressure_pa: float = VALVE_SUPPLY_PRESSURE_PA
    atmospheric_pressure_pa: float = ATMOSPHERIC_PRESSURE_PA
    air_temperature_k: float = DEFAULT_AIR_TEMPERATURE_K
    fill_conductance_m3_per_s_pa: float = VALVE_CONDUCTANCE_M3_PER_S_PA
    vent_conductance_m3_per_s_pa: float = VALVE_CONDUCTANCE_M3_PER_S_PA
    critical_pressure_ratio: float = VALVE_CRITICAL_PRESSURE_RATIO
    thermal_time_constant_s: float = 40.0
    rtol: float = 1.0e-8
    integrator: str = "dopri5"  # INTEGRATORS: the fast path, or the LSODA reference

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {self.model!r}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {self.integrator!r}")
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


PLANT_PARAMETERS = (
    ParameterTable(
        ParameterSpec(name, description, minimum, maximum, read_only=True)
        for name, description, minimum, maximum in (
            # above 5 mm the piston can reach the cylinder end near resonance (no end stops in the model)
            ("eccentricity_m", "cam eccentricity U [m] (<= 5 mm: the model has no end stops)", 1e-6, 5e-3),
            (
                "motor_time_constant_s",
                "cam speed lag of the emulated (speed-controlled) drive [s]",
                0.001,
                10.0,
            ),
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
    )
    + CAM_MOTOR_PARAMETERS.nested("cam_motor")
    + ParameterTable(
        [
            ParameterSpec("model", f"plant model: {' | '.join(MODELS)}", read_only=True),
            ParameterSpec(
                "integrator",
                f"plant integrator: {' | '.join(INTEGRATORS)} (lsoda: the reference)",
                read_only=True,
            ),
        ]
    )
)
"""The sim plant's parameters of PlantConfig (the geometry is GEOMETRY_PARAMETERS, shared by every node)."""


@dataclass(frozen=True)
class PlantInputs:
    """Inputs held constant over one integration chunk."""

    cam_speed_command_rad_s: float = 0.0  # the speed-controlled drive's command
    valve_command: float = 0.0  # -1 full vent .. +1 full fill (a PWM duty: its mean opening)
    motor_stalled: bool = False
    bridge_duty: float | None = None  # -1..1: the H-bridge drives the DC motor (None: speed-controlled)


def _constants(cfg: PlantConfig) -> np.ndarray:
    """The derived constants of the compiled right-hand side (plant_kernel's C_* layout)."""
    g = cfg.geometry
    c = np.zeros(N_CONSTANTS)
    c[C_M1], c[C_K1], c[C_C1] = g.sprung_mass_kg, g.spring_rate_n_per_m, g.system_damping_n_s_per_m
    c[C_S], c[C_VC], c[C_VT] = g.piston_area_m2, g.cylinder_volume_m3, g.tank_volume_m3
    c[C_N], c[C_CR], c[C_CA] = g.polytropic_index, g.capillary_conductance_m3_per_pa_s, dashpot_n_s_per_m(g)
    c[C_KA_PER_P] = spring_per_pi_over_nt_m(g) / g.tank_volume_ratio
    c[C_T0], c[C_P_SUPPLY], c[C_P_ATM] = (
        cfg.air_temperature_k,
        cfg.supply_pressure_pa,
        cfg.atmospheric_pressure_pa,
    )
    c[C_FILL_PORT] = 0.5 * cfg.fill_conductance_m3_per_s_pa
    c[C_VENT_PORT] = 0.5 * cfg.vent_conductance_m3_per_s_pa
    c[C_B], c[C_TAU_TH], c[C_TAU_M] = (
        cfg.critical_pressure_ratio,
        cfg.thermal_time_constant_s,
        cfg.motor_time_constant_s,
    )
    c[C_ECC], c[C_PAPER] = cfg.eccentricity_m, float(cfg.model == "paper")
    m = cfg.cam_motor
    c[C_MOTOR_V], c[C_MOTOR_R], c[C_MOTOR_L] = m.supply_voltage_v, m.resistance_ohm, m.inductance_h
    c[C_MOTOR_K], c[C_GEAR], c[C_GEAR_EFF] = m.torque_constant_nm_per_a, m.gear_ratio, m.gear_efficiency
    c[C_J_SHAFT], c[C_B_VISC] = m.shaft_inertia_kg_m2, m.viscous_friction_nm_s_per_rad
    c[C_T_COULOMB], c[C_BASE_MASS] = m.coulomb_friction_nm, m.base_mass_kg
    return c


def _input_vector(inputs: PlantInputs) -> np.ndarray:
    u = np.zeros(N_INPUTS)
    u[U_CAM], u[U_VALVE] = inputs.cam_speed_command_rad_s, inputs.valve_command
    u[U_STALLED] = 1.0 if inputs.motor_stalled else 0.0
    if inputs.bridge_duty is not None:
        u[U_BRIDGE], u[U_DUTY] = 1.0, max(-1.0, min(1.0, inputs.bridge_duty))
    return u


class Plant:
    """Integrates the plant from its current state; deterministic (no randomness inside).

    ``steps`` counts the accepted dopri5 steps, ``lsoda_fallbacks`` the chunks the fast path handed to LSODA.
    """

    def __init__(self, config: PlantConfig, initial_pressure_pa: float = 2.0e5) -> None:
        check_positive("initial_pressure_pa", initial_pressure_pa)
        self.config = config
        self._c = _constants(config)
        self._tol = np.array([config.rtol, *ABSOLUTE_TOLERANCES])
        self._work = np.empty((WORK_ROWS, N_STATES))
        self._h_s = 1e-4  # dopri5's next trial step, carried across chunks
        self._lsoda_until_s = -math.inf
        self.steps = 0
        self.lsoda_fallbacks = 0
        t0 = config.air_temperature_k
        p = float(initial_pressure_pa)
        self.state = np.array([0.0, 0.0, p, p, p, p, t0, t0, 0.0, 0.0, 0.0, 0.0])
        self.t_s = 0.0

    def derivative(self, state: Sequence[float], inputs: PlantInputs) -> np.ndarray:
        """Time derivative of ``state`` for ``inputs`` (the ODE right-hand side)."""
        out = np.empty(N_STATES)
        rhs(np.asarray(state, dtype=float), self._c, _input_vector(inputs), out)
        return out

    def set_cam_speed(self, speed_rad_s: float) -> None:
        """Put the cam at a speed instantly (tests and steady-state experiments)."""
        self.state[OMEGA] = float(speed_rad_s)

    def advance(
        self, t_end_s: float, inputs: PlantInputs, sample_times_s: Sequence[float] | np.ndarray = ()
    ) -> np.ndarray:
        """Integrate to ``t_end_s`` with constant ``inputs``; return the states at ``sample_times_s`` (rows).

        Sample times must be sorted and within [t_s, t_end_s]; the result has shape (len(samples), N_STATES).
        """
        t_end_s = float(t_end_s)
        if t_end_s < self.t_s:
            raise ValueError(f"t_end_s ({t_end_s}) is before the plant time ({self.t_s})")
        samples = np.ascontiguousarray(sample_times_s, dtype=float).reshape(-1)
        u = _input_vector(inputs)
        if self.config.integrator == "lsoda" or self.t_s < self._lsoda_until_s:
            rows = self._advance_lsoda(t_end_s, u, samples)
        else:
            rows = self._advance_dopri5(t_end_s, u, samples)
        self.t_s = t_end_s
        return rows

    def _advance_dopri5(self, t_end_s: float, u: np.ndarray, samples: np.ndarray) -> np.ndarray:
        rows = np.empty((samples.size, N_STATES))
        self.state = np.ascontiguousarray(self.state, dtype=float)  # the compiled code takes C float64
        budget = 100 + int(MAX_STEPS_PER_S * (t_end_s - self.t_s))
        status, h, steps = dopri5_advance(
            self.state, self.t_s, t_end_s, self._h_s, self._c, u, self._tol, samples, rows, self._work, budget
        )  # the state in place; left as it was on a failure
        if status == BAD_SAMPLES:
            raise ValueError("sample_times_s must be sorted and within [t_s, t_end_s]")
        if status != OK:  # too stiff for an explicit scheme here: LSODA takes over for a while
            self.lsoda_fallbacks += 1
            self._lsoda_until_s = t_end_s + STIFF_RETRY_S
            return self._advance_lsoda(t_end_s, u, samples)
        self._h_s = h
        self.steps += steps
        return rows

    def _advance_lsoda(self, t_end_s: float, u: np.ndarray, samples: np.ndarray) -> np.ndarray:
        if samples.size and (samples[0] < self.t_s or samples[-1] > t_end_s or np.any(np.diff(samples) < 0)):
            raise ValueError("sample_times_s must be sorted and within [t_s, t_end_s]")
        times = np.concatenate(([self.t_s], samples, [t_end_s]))
        distinct = np.concatenate(([True], np.diff(times) > TIME_RESOLUTION_S))
        group = np.cumsum(distinct) - 1  # instants closer than the resolution share one state
        if group[-1] == 0:
            return np.tile(self.state, (samples.size, 1))
        # imported here: scipy.integrate costs sim_plant about 0.5 s of start-up (2 s loaded), and LSODA
        # runs only as the reference integrator or in a stiff fallback (rare: the first one pays the import)
        from scipy.integrate import odeint

        c, out = self._c, np.empty(N_STATES)

        def derivative(_t: float, y: np.ndarray) -> np.ndarray:
            rhs(y, c, u, out)
            return out  # odeint copies it before the next call

        result, info = odeint(
            derivative,
            self.state,
            times[distinct],
            tfirst=True,
            rtol=self.config.rtol,
            atol=ABSOLUTE_TOLERANCES,
            full_output=True,
            mxstep=100000,
        )
        if info["message"] != "Integration successful.":
            raise RuntimeError(f"plant integration failed at t = {self.t_s:.6f} s: {info['message']}")
        self.state = result[-1].copy()
        self.state[ANGLE] = math.fmod(self.state[ANGLE], 2.0 * math.pi)
        return np.asarray(result[group[1:-1]])

    def base_position_m(self, states: np.ndarray) -> np.ndarray:
        """u = U sin(angle) [m] for state rows."""
        return np.asarray(self._c[C_ECC] * np.sin(np.asarray(states)[..., ANGLE]))

    def base_velocity_m_s(self, states: np.ndarray) -> np.ndarray:
        """u' = U cos(angle) omega [m/s] for state rows."""
        s = np.asarray(states)
        return np.asarray(self._c[C_ECC] * np.cos(s[..., ANGLE]) * s[..., OMEGA])

    def operating_pressure_pa(self, states: np.ndarray | None = None) -> np.ndarray:
        """Static operating pressure pi [Pa abs]: mean of the two tank pressures (what the theory uses)."""
        s = self.state if states is None else np.asarray(states)
        return np.asarray(0.5 * (s[..., PT1] + s[..., PT2]))

    @property
    def air_mass_kg(self) -> float:
        """Air in chambers and tanks [kg], the chambers counted at T0 (the integrators' conservation check:
        exact for n = 1; with n > 1 the heat dissipated in the adiabatic chambers shows as a slow gain)."""
        c, s = self._c, self.state
        v_c, v_t, area, t0 = c[C_VC], c[C_VT], c[C_S], c[C_T0]
        if c[C_PAPER]:
            return float(s[PT1] * 2.0 * (v_c + v_t) / (_R * s[TT1]))
        z = s[X1] - float(self.base_position_m(s))
        chambers = (s[PC1] * (v_c - area * z) + s[PC2] * (v_c + area * z)) / (_R * t0)
        return float(chambers + v_t * (s[PT1] / s[TT1] + s[PT2] / s[TT2]) / _R)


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
