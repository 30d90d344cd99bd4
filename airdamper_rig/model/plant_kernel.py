"""Compiled core of the plant ODE (numba, no ROS): the right-hand side and an adaptive Dormand-Prince 5(4)
integrator with dense output. ``model/plant.py`` is the Python API around it; the physics is described there.

Both integrators of the plant use this one right-hand side: the fast path (``dopri5_advance`` below, one
compiled call per chunk, step size carried across chunks, error controlled per step like LSODA's, the states
at the sample instants from the 4th-order continuous extension) and the LSODA reference (scipy ``odeint``
calling ``rhs`` through a thin Python wrapper).

Arrays: ``c`` holds the derived constants (indices ``C_*``), ``u`` the inputs of a chunk (``U_*``), ``y`` the
state (indices ``X1`` ... ``Y``, SI units).
"""

from __future__ import annotations

import math

import numpy as np

from airdamper_rig.model import pneumatics
from airdamper_rig.model.compiled import compiled, compiled_copy
from airdamper_rig.model.geometry import GAS_CONSTANT_AIR_J_PER_KG_K
from airdamper_rig.model.motor import GRAVITY_M_S2, W_SMOOTH_RAD_S

X1, V1, PC1, PC2, PT1, PT2, TT1, TT2, ANGLE, OMEGA, Y, IA = range(12)
N_STATES = 12
STALL_TIME_CONSTANT_S = 0.02

(
    C_M1,
    C_K1,
    C_C1,
    C_S,
    C_VC,
    C_VT,
    C_N,
    C_CR,
    C_CA,
    C_KA_PER_P,
    C_T0,
    C_P_SUPPLY,
    C_P_ATM,
    C_FILL_PORT,
    C_VENT_PORT,
    C_B,
    C_TAU_TH,
    C_TAU_M,
    C_ECC,
    C_PAPER,
    C_MOTOR_V,
    C_MOTOR_R,
    C_MOTOR_L,
    C_MOTOR_K,
    C_GEAR,
    C_GEAR_EFF,
    C_J_SHAFT,
    C_B_VISC,
    C_T_COULOMB,
    C_BASE_MASS,
) = range(30)
N_CONSTANTS = 30
U_CAM, U_VALVE, U_STALLED, U_BRIDGE, U_DUTY = range(5)
N_INPUTS = 5

# dopri5_advance status codes
OK, TOO_MANY_STEPS, NOT_FINITE, BAD_SAMPLES = range(4)

_R = GAS_CONSTANT_AIR_J_PER_KG_K
# numba signatures (C-contiguous float64 vectors and matrices): compiled at import, never in the plant loop
_RHS_SIGNATURE = "void(f8[::1], f8[::1], f8[::1], f8[::1])"

# the flow laws of model/pneumatics.py (plain Python there, for the hardware nodes), compiled for the plant
iso6358_flow_function = compiled_copy(pneumatics.iso6358_flow_function, "f8(f8, f8)")
iso6358_mass_flow_kg_s = compiled_copy(
    pneumatics.iso6358_mass_flow_kg_s,
    "f8(f8, f8, f8, f8, f8, f8)",
    iso6358_flow_function=iso6358_flow_function,
)
capillary_mass_flow_kg_s = compiled_copy(pneumatics.capillary_mass_flow_kg_s, "f8(f8, f8, f8, f8)")


@compiled("f8(f8[::1], f8, f8, f8)")
def _valve_flow(c: np.ndarray, p_t: float, t_t: float, command: float) -> float:
    """Mass flow [kg/s] into one tank port: fill from supply (command > 0) or vent to atmosphere (< 0)."""
    if command > 0.0:
        return iso6358_mass_flow_kg_s(c[C_P_SUPPLY], p_t, c[C_T0], t_t, command * c[C_FILL_PORT], c[C_B])
    if command < 0.0:
        return -iso6358_mass_flow_kg_s(p_t, c[C_P_ATM], t_t, c[C_T0], -command * c[C_VENT_PORT], c[C_B])
    return 0.0


@compiled("UniTuple(f8, 2)(f8[::1], f8, f8, f8, f8, f8)")
def _tank_rates(
    c: np.ndarray, p: float, t: float, volume: float, m_pipe: float, m_valve: float
) -> tuple[float, float]:
    """(dp/dt, dT/dt) of a tank; inflows [kg/s] from pipe and valve arrive at T0, outflows leave at T."""
    t0 = c[C_T0]
    if c[C_TAU_TH] <= 0.0:
        return c[C_N] * _R * t0 * (m_pipe + m_valve) / volume, 0.0
    enthalpy = m_pipe * (t0 if m_pipe > 0.0 else t) + m_valve * (t0 if m_valve > 0.0 else t)
    dp = c[C_N] * _R * enthalpy / volume + p / t * (t0 - t) / c[C_TAU_TH]
    return dp, t * (dp / p - (m_pipe + m_valve) * _R * t / (p * volume))


@compiled("UniTuple(f8, 2)(f8[::1], f8[::1], f8[::1], f8)")
def _cam_rates(c: np.ndarray, y: np.ndarray, u: np.ndarray, x1_accel: float) -> tuple[float, float]:
    """(w', i') of the cam drive (model/motor.py): an ideal speed-controlled drive (first-order lag, the
    emulated board; no current) or, with ``u[U_BRIDGE]``, the DC gearmotor on its H-bridge loaded by the base
    (``x1_accel``: the sprung mass's acceleration [m/s^2])."""
    omega, current = y[OMEGA], y[IA]
    if u[U_BRIDGE] == 0.0:
        rate = -omega / STALL_TIME_CONSTANT_S if u[U_STALLED] != 0.0 else (u[U_CAM] - omega) / c[C_TAU_M]
        return float(rate), -current * c[C_MOTOR_R] / c[C_MOTOR_L]
    emf = c[C_MOTOR_K] * c[C_GEAR] * omega
    current_rate = (u[U_DUTY] * c[C_MOTOR_V] - c[C_MOTOR_R] * current - emf) / c[C_MOTOR_L]
    if u[U_STALLED] != 0.0:
        return -omega / STALL_TIME_CONSTANT_S, current_rate
    angle = y[ANGLE]
    lever = c[C_ECC] * math.cos(angle)  # du/dtheta [m]
    weight = (c[C_BASE_MASS] + c[C_M1]) * GRAVITY_M_S2
    centripetal = -c[C_BASE_MASS] * c[C_ECC] * math.sin(angle) * omega * omega
    load = lever * (weight + c[C_M1] * x1_accel + centripetal)
    drive = c[C_GEAR_EFF] * c[C_GEAR] * c[C_MOTOR_K] * current
    friction = c[C_B_VISC] * omega + c[C_T_COULOMB] * math.tanh(omega / W_SMOOTH_RAD_S)
    inertia = c[C_J_SHAFT] + c[C_BASE_MASS] * lever * lever
    return (drive - friction - load) / inertia, current_rate


@compiled(_RHS_SIGNATURE)
def _rhs_physical(y: np.ndarray, c: np.ndarray, u: np.ndarray, out: np.ndarray) -> None:
    angle, omega = y[ANGLE], y[OMEGA]
    z = y[X1] - c[C_ECC] * math.sin(angle)
    dz = y[V1] - c[C_ECC] * math.cos(angle) * omega
    s, t0 = c[C_S], c[C_T0]
    pc1, pc2, pt1, pt2 = y[PC1], y[PC2], y[PT1], y[PT2]
    m1 = capillary_mass_flow_kg_s(pc1, pt1, c[C_CR], t0)
    m2 = capillary_mass_flow_kg_s(pc2, pt2, c[C_CR], t0)
    out[X1] = y[V1]
    out[V1] = (-c[C_K1] * z - c[C_C1] * dz - s * (pc1 - pc2)) / c[C_M1]
    out[PC1] = c[C_N] * (-_R * t0 * m1 + pc1 * s * dz) / (c[C_VC] - s * z)
    out[PC2] = c[C_N] * (-_R * t0 * m2 - pc2 * s * dz) / (c[C_VC] + s * z)
    valve = u[U_VALVE]
    out[PT1], out[TT1] = _tank_rates(c, pt1, y[TT1], c[C_VT], m1, _valve_flow(c, pt1, y[TT1], valve))
    out[PT2], out[TT2] = _tank_rates(c, pt2, y[TT2], c[C_VT], m2, _valve_flow(c, pt2, y[TT2], valve))
    out[ANGLE] = omega
    out[OMEGA], out[IA] = _cam_rates(c, y, u, out[V1])
    out[Y] = 0.0


@compiled(_RHS_SIGNATURE)
def _rhs_paper(y: np.ndarray, c: np.ndarray, u: np.ndarray, out: np.ndarray) -> None:
    angle, omega, p, t = y[ANGLE], y[OMEGA], y[PT1], y[TT1]
    base = c[C_ECC] * math.sin(angle)
    force = c[C_KA_PER_P] * p * (y[Y] - base)  # = c_a (x1' - y'), transmitted by the Maxwell element
    valve = 2.0 * _valve_flow(c, p, t, u[U_VALVE])
    dp, dt = _tank_rates(c, p, t, 2.0 * (c[C_VC] + c[C_VT]), 0.0, valve)
    out[X1] = y[V1]
    out[V1] = (
        -c[C_K1] * (y[X1] - base) - c[C_C1] * (y[V1] - c[C_ECC] * math.cos(angle) * omega) - force
    ) / c[C_M1]
    out[PC1] = out[PC2] = out[PT1] = out[PT2] = dp
    out[TT1] = out[TT2] = dt
    out[ANGLE] = omega
    out[OMEGA], out[IA] = _cam_rates(c, y, u, out[V1])
    out[Y] = y[V1] - force / c[C_CA]


@compiled(_RHS_SIGNATURE)
def rhs(y: np.ndarray, c: np.ndarray, u: np.ndarray, out: np.ndarray) -> None:
    """The plant ODE: ``out`` = dy/dt at state ``y`` for constants ``c`` and inputs ``u``."""
    if c[C_PAPER] != 0.0:
        _rhs_paper(y, c, u, out)
    else:
        _rhs_physical(y, c, u, out)


# Dormand & Prince (1980) RK5(4)7FM tableau, and Hairer's 4th-order continuous extension (dopri5 "contd5")
_A21 = 1.0 / 5.0
_A31, _A32 = 3.0 / 40.0, 9.0 / 40.0
_A41, _A42, _A43 = 44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0
_A51, _A52, _A53, _A54 = 19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0
_A61, _A62, _A63 = 9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0
_A64, _A65 = 49.0 / 176.0, -5103.0 / 18656.0
_A71, _A73, _A74, _A75, _A76 = 35.0 / 384.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0
_E1, _E3, _E4 = 71.0 / 57600.0, -71.0 / 16695.0, 71.0 / 1920.0
_E5, _E6, _E7 = -17253.0 / 339200.0, 22.0 / 525.0, -1.0 / 40.0
_D1, _D3 = -12715105075.0 / 11282082432.0, 87487479700.0 / 32700410799.0
_D4, _D5 = -10690763975.0 / 1880347072.0, 701980252875.0 / 199316789632.0
_D6, _D7 = -1453857185.0 / 822651844.0, 69997945.0 / 29380423.0
_SAFETY, _FAC_MIN, _FAC_MAX, _BETA = 0.9, 0.2, 10.0, 0.04
_ALPHA = 0.2 - 0.75 * _BETA
WORK_ROWS = 12  # rows of the scratch array dopri5_advance needs


@compiled(
    "Tuple((i8, f8, i8))(f8[::1], f8, f8, f8, f8[::1], f8[::1], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], i8)"
)
def dopri5_advance(
    y: np.ndarray,
    t0: float,
    t_end: float,
    h: float,
    c: np.ndarray,
    u: np.ndarray,
    tol: np.ndarray,
    samples: np.ndarray,
    rows: np.ndarray,
    work: np.ndarray,
    max_steps: int,
) -> tuple[int, float, int]:
    """Integrate ``y`` (in place) from ``t0`` to ``t_end`` with constant inputs; states at ``samples``
    (sorted, within [t0, t_end]) go to ``rows``. ``tol`` = [rtol, atol per state...]; ``h`` is the first
    trial step. Returns (status, proposed next step, accepted steps); at the end the cam angle is wrapped to
    (-2 pi, 2 pi); on a failure ``y`` is unchanged."""
    n = y.size
    n_samples = samples.size
    for i in range(n_samples):
        if samples[i] < t0 or samples[i] > t_end or (i > 0 and samples[i] < samples[i - 1]):
            return BAD_SAMPLES, h, 0
    k1, k2, k3, k4, k5, k6, k7 = work[0], work[1], work[2], work[3], work[4], work[5], work[6]
    y_new, y_stage, y_start, r_diff, r_cont = work[7], work[8], work[9], work[10], work[11]
    y_start[:] = y
    i_s = 0
    while i_s < n_samples and samples[i_s] <= t0:
        rows[i_s, :] = y
        i_s += 1
    if t_end <= t0:
        return OK, h, 0
    rtol = tol[0]
    rhs(y, c, u, k1)
    t = t0
    err_old = 1e-4
    rejected = False
    steps = 0
    attempts = 0
    while True:
        attempts += 1
        if attempts > max_steps:
            y[:] = y_start
            return TOO_MANY_STEPS, h, steps
        last = t + 1.01 * h >= t_end
        h_proposed = h
        if last:
            h = t_end - t
        for i in range(n):
            y_stage[i] = y[i] + h * _A21 * k1[i]
        rhs(y_stage, c, u, k2)
        for i in range(n):
            y_stage[i] = y[i] + h * (_A31 * k1[i] + _A32 * k2[i])
        rhs(y_stage, c, u, k3)
        for i in range(n):
            y_stage[i] = y[i] + h * (_A41 * k1[i] + _A42 * k2[i] + _A43 * k3[i])
        rhs(y_stage, c, u, k4)
        for i in range(n):
            y_stage[i] = y[i] + h * (_A51 * k1[i] + _A52 * k2[i] + _A53 * k3[i] + _A54 * k4[i])
        rhs(y_stage, c, u, k5)
        for i in range(n):
            y_stage[i] = y[i] + h * (_A61 * k1[i] + _A62 * k2[i] + _A63 * k3[i] + _A64 * k4[i] + _A65 * k5[i])
        rhs(y_stage, c, u, k6)
        for i in range(n):
            y_new[i] = y[i] + h * (_A71 * k1[i] + _A73 * k3[i] + _A74 * k4[i] + _A75 * k5[i] + _A76 * k6[i])
        rhs(y_new, c, u, k7)
        err = 0.0
        for i in range(n):
            e = h * (_E1 * k1[i] + _E3 * k3[i] + _E4 * k4[i] + _E5 * k5[i] + _E6 * k6[i] + _E7 * k7[i])
            scale = tol[i + 1] + rtol * max(abs(y[i]), abs(y_new[i]))
            err += (e / scale) ** 2
        err = math.sqrt(err / n)
        if not math.isfinite(err):
            if h < 1e-12 * max(1.0, abs(t)):
                y[:] = y_start
                return NOT_FINITE, h_proposed, steps
            h *= 0.1
            rejected = True
            continue
        if err > 1.0:
            h *= max(_FAC_MIN, _SAFETY * err**-_ALPHA)
            rejected = True
            continue
        t_next = t_end if last else t + h
        if i_s < n_samples and samples[i_s] <= t_next:
            for i in range(n):
                r_diff[i] = y_new[i] - y[i]
                r_cont[i] = h * (
                    _D1 * k1[i] + _D3 * k3[i] + _D4 * k4[i] + _D5 * k5[i] + _D6 * k6[i] + _D7 * k7[i]
                )
            while i_s < n_samples and (last or samples[i_s] <= t_next):
                theta = (samples[i_s] - t) / h
                theta1 = 1.0 - theta
                for i in range(n):
                    spline = h * k1[i] - r_diff[i]
                    rows[i_s, i] = y[i] + theta * (
                        r_diff[i]
                        + theta1 * (spline + theta * (r_diff[i] - h * k7[i] - spline + theta1 * r_cont[i]))
                    )
                i_s += 1
        y[:] = y_new
        k1[:] = k7
        t = t_next
        steps += 1
        factor = (
            min(_FAC_MAX, max(_FAC_MIN, _SAFETY * err**-_ALPHA * err_old**_BETA)) if err > 0 else _FAC_MAX
        )
        if rejected:
            factor = min(factor, 1.0)
        rejected = False
        err_old = max(err, 1e-4)
        h_next = h * factor
        if last:
            y[ANGLE] = np.fmod(y[ANGLE], 2.0 * math.pi)
            return OK, max(h_next, h_proposed) if h < h_proposed else h_next, steps
        h = h_next
