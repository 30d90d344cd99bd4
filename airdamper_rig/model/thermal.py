"""Tank gas temperature after a pressure change, and what it does to the transmissibility.

Filling a tank adds air at the wall temperature T0 and compresses the air inside, so the gas ends warmer:
with n the polytropic index and no heat exchange during the fill, p2 = p1 + n R T0 dm / V gives
T2 / T0 = p2 / (p1 + (p2 - p1) / n), about 1 + (1 - 1/n) dp / p2 (venting cools it the same way). The gas
then relaxes to T0 with the tanks' thermal time constant (20-60 s, PHYSICS.md).

A warm tank is a stiffer spring: the capillary returns air at T0 to it, but the air it breathes out leaves
at T, so over a cycle dp/dt = n R T_in m / V with T_in between T0 and T, and the tank spring is
k_t = k (1 + T / T0) / 2 while the cylinder spring (K_c = Nt k, chambers at T0) and the dashpot stay.
Measured on the plant ODE (zeta_a 0.30 after a fill from 2.0 to 2.41 bar, tank gas 3 % warm at first):
-0.08 to -0.12 % in Mt1 at lambda 0.5-0.9, within the noise of what this predicts.

The pressure controller reports the damper as it acts: k and zeta_a at the observed gas temperature
(:func:`warm_operating_point`), so a point measured while the gas relaxes carries its own operating point;
the theory at it is :func:`operating_point_frf`, with the spring factor c that the reported k and the
pressure imply (k over k at T0 for that pressure).
"""

from __future__ import annotations

import math

import numpy as np

from airdamper_rig.model.frf import frf_three_element
from airdamper_rig.model.geometry import check_non_negative, check_positive


def fill_temperature_ratio(pressure_from_pa: float, pressure_to_pa: float, polytropic_index: float) -> float:
    """T / T0 of the tank gas right after a fill or vent from ``pressure_from_pa`` to ``pressure_to_pa``
    with no heat exchange (fill: inflow at T0; vent: the gas left behind expands polytropically)."""
    p1 = float(check_positive("pressure_from_pa", pressure_from_pa))
    p2 = float(check_positive("pressure_to_pa", pressure_to_pa))
    n = float(check_positive("polytropic_index", polytropic_index))
    if p2 >= p1:
        return p2 / (p1 + (p2 - p1) / n)
    return float((p2 / p1) ** ((n - 1.0) / n))


def warm_spring_factor(temperature_ratio: float) -> float:
    """c = (1 + T / T0) / 2: the warm tank's spring over the same tank at T0 (module docstring)."""
    return 0.5 * (1.0 + float(check_positive("temperature_ratio", temperature_ratio)))


def warm_operating_point(k: float, zeta_a: float, temperature_ratio: float) -> tuple[float, float]:
    """(k, zeta_a) of the damper with its tank gas at ``temperature_ratio`` T / T0, from their values at T0:
    the tank spring scaled by c, the dashpot unchanged (zeta_a = c_a / (2 sqrt(k_a m1)))."""
    c = warm_spring_factor(temperature_ratio)
    return c * k, zeta_a / math.sqrt(c)


def operating_point_frf(
    frequency_ratio: float | np.ndarray,
    k: float,
    zeta_a: float,
    zeta1: float,
    tank_volume_ratio: float,
    spring_factor: float = 1.0,
) -> np.ndarray:
    """X1/U of the three-element model at an operating point reported as (k, zeta_a) of the damper as it
    acts (the tank spring at its gas temperature, ``spring_factor`` c over the same tank at T0): the
    cylinder spring Nt k_a stays at T0, so its ratio to the reported k is Nt / c. With c = 1 this is
    ``frf_three_element``."""
    c = float(check_positive("spring_factor", spring_factor))
    return frf_three_element(frequency_ratio, k, zeta_a, zeta1, tank_volume_ratio / c)


def warm_tank_frf(
    frequency_ratio: float | np.ndarray,
    k: float,
    zeta_a: float,
    zeta1: float,
    tank_volume_ratio: float,
    temperature_ratio: float,
) -> np.ndarray:
    """X1/U of the three-element model with the tank gas at ``temperature_ratio`` T / T0: the tank spring
    scaled by (1 + T/T0) / 2, the cylinder spring and the dashpot unchanged."""
    # k' = c k, Nt' = Nt / c (K_c = Nt k), zeta_a' = zeta_a / sqrt(c) (alpha = 2 sqrt(k) zeta_a)
    warm_k, warm_zeta_a = warm_operating_point(k, zeta_a, temperature_ratio)
    c = warm_spring_factor(temperature_ratio)
    return operating_point_frf(frequency_ratio, warm_k, warm_zeta_a, zeta1, tank_volume_ratio, c)


def temperature_sensitivity(
    frequency_ratio: float | np.ndarray, k: float, zeta_a: float, zeta1: float, tank_volume_ratio: float
) -> np.ndarray:
    """d ln Mt1 / d (T / T0) at T = T0 (relative change of Mt1 per relative tank temperature excess)."""
    step = 1e-4
    warm = np.abs(warm_tank_frf(frequency_ratio, k, zeta_a, zeta1, tank_volume_ratio, 1.0 + step))
    cold = np.abs(warm_tank_frf(frequency_ratio, k, zeta_a, zeta1, tank_volume_ratio, 1.0 - step))
    return np.asarray((np.log(warm) - np.log(cold)) / (2.0 * step), dtype=float)


def relaxation_time_s(
    temperature_excess: float, sensitivity: float, tolerance_rel: float, time_constant_s: float
) -> float:
    """How long [s] a tank ``temperature_excess`` (|T/T0 - 1|, decaying with ``time_constant_s``) takes
    until it moves Mt1 by at most ``tolerance_rel`` at ``sensitivity`` (d ln Mt1 / d (T/T0))."""
    excess = abs(float(temperature_excess)) * abs(float(sensitivity))
    tol = float(check_positive("tolerance_rel", tolerance_rel))
    tau = float(check_non_negative("time_constant_s", time_constant_s))
    if excess <= tol or tau == 0.0:
        return 0.0
    return tau * math.log(excess / tol)
