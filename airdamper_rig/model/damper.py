"""Air damper design equations (paper eqs 1-10, corrected) and their inversion. SI units throughout.

Vectorised over the operating pressure ``pressure_pa`` (ABSOLUTE, Pa). Symbols follow docs/physics.md:
k_a = 2 n pi s^2 / v_t (tank air spring), K_c = 2 n pi s^2 / v_c (cylinder air spring),
c_a = 2 s^2 / c_r (capillary dashpot, independent of pressure), zeta_a = c_a / (2 m1 w_a).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from airdamper_rig.model.geometry import RigGeometry, check_positive


@dataclass(frozen=True)
class DamperProperties:
    """Damper state at one (or an array of) operating pressure(s). All arrays broadcast like the input."""

    pressure_pa: np.ndarray
    pi_over_nt_pa: np.ndarray
    tank_spring_n_per_m: np.ndarray  # k_a
    cylinder_spring_n_per_m: np.ndarray  # K_c = Nt k_a
    k: np.ndarray  # k_a / k1
    dashpot_n_s_per_m: float  # c_a
    zeta_a: np.ndarray
    alpha: float  # c_a w1 / k1 = 2 sqrt(k) zeta_a
    q1: float  # zeta_a = Q1 l / d^4 / sqrt(pi/Nt)
    q2: float  # zeta_a sqrt(k)


def dashpot_n_s_per_m(geom: RigGeometry) -> float:
    """Capillary dashpot c_a = 2 s^2 / c_r [N s/m]; both sides of the double-acting cylinder."""
    return 2.0 * geom.piston_area_m2**2 / geom.capillary_conductance_m3_per_pa_s


def q1_coefficient(geom: RigGeometry) -> float:
    """Q1 = (128 mu s / pi) sqrt(v_c / (2 n m1)) [SI], so zeta_a = Q1 (l/d^4) / sqrt(pi/Nt) (eq 9)."""
    return (
        128.0
        * geom.air_viscosity_pa_s
        * geom.piston_area_m2
        / math.pi
        * math.sqrt(geom.cylinder_volume_m3 / (2.0 * geom.polytropic_index * geom.sprung_mass_kg))
    )


def q2_coefficient(geom: RigGeometry) -> float:
    """Q2 = zeta_a sqrt(k) = c_a / (2 sqrt(k1 m1)) [-], constant for a fixed geometry (eq 10 corrected)."""
    return dashpot_n_s_per_m(geom) / (2.0 * math.sqrt(geom.spring_rate_n_per_m * geom.sprung_mass_kg))


def spring_per_pi_over_nt_m(geom: RigGeometry) -> float:
    """2 n s^2 / v_c [m], so k_a = (2 n s^2 / v_c)(pi / Nt) (eq 1)."""
    return 2.0 * geom.polytropic_index * geom.piston_area_m2**2 / geom.cylinder_volume_m3


def damper_properties(geom: RigGeometry, pressure_pa: float | np.ndarray) -> DamperProperties:
    """Forward design equations: absolute operating pressure [Pa] -> k_a, K_c, k, c_a, zeta_a, Q1, Q2."""
    p = check_positive("pressure_pa", pressure_pa)
    pi_over_nt = p / geom.tank_volume_ratio
    k_a = spring_per_pi_over_nt_m(geom) * pi_over_nt
    c_a = dashpot_n_s_per_m(geom)
    w_a = np.sqrt(k_a / geom.sprung_mass_kg)
    zeta_a = c_a / (2.0 * geom.sprung_mass_kg * w_a)
    return DamperProperties(
        pressure_pa=p,
        pi_over_nt_pa=pi_over_nt,
        tank_spring_n_per_m=k_a,
        cylinder_spring_n_per_m=geom.tank_volume_ratio * k_a,
        k=k_a / geom.spring_rate_n_per_m,
        dashpot_n_s_per_m=c_a,
        zeta_a=zeta_a,
        alpha=c_a * geom.natural_frequency_rad_s / geom.spring_rate_n_per_m,
        q1=q1_coefficient(geom),
        q2=q2_coefficient(geom),
    )


@dataclass(frozen=True)
class PressureScaling:
    """k and zeta_a at any operating pressure without the design equations: k_a (hence k) is proportional to
    the pressure and zeta_a = c_a / (2 sqrt(m1 k_a)) to 1 / sqrt(pressure) (c_a does not depend on it). For
    per-sample use (the pressure controller's /damper/k and /damper/zeta_a); equal to
    :func:`damper_properties` to rounding."""

    k_per_pa: float
    zeta_a_sqrt_pa: float

    @classmethod
    def of(cls, geom: RigGeometry, reference_pa: float = 1e5) -> PressureScaling:
        props = damper_properties(geom, reference_pa)
        return cls(float(props.k) / reference_pa, float(props.zeta_a) * math.sqrt(reference_pa))

    def k(self, pressure_pa: float) -> float:
        return self.k_per_pa * pressure_pa

    def zeta_a(self, pressure_pa: float) -> float:
        return self.zeta_a_sqrt_pa / math.sqrt(pressure_pa)


def zeta_a_at_pressure(geom: RigGeometry, pressure_pa: float | np.ndarray) -> np.ndarray:
    """zeta_a = Q1 (l/d^4) / sqrt(pi/Nt) for an absolute pressure [Pa]."""
    return damper_properties(geom, pressure_pa).zeta_a


def k_at_pressure(geom: RigGeometry, pressure_pa: float | np.ndarray) -> np.ndarray:
    """k = k_a / k1 for an absolute pressure [Pa]."""
    return damper_properties(geom, pressure_pa).k


def pressure_for_zeta_a(geom: RigGeometry, zeta_a: float | np.ndarray) -> np.ndarray:
    """Inversion: pi = Nt (Q1 l / (d^4 zeta_a))^2 [Pa absolute] that gives air damping ratio zeta_a."""
    z = check_positive("zeta_a", zeta_a)
    pi_over_nt = (q1_coefficient(geom) * geom.pipe_length_m / (geom.pipe_diameter_m**4 * z)) ** 2
    return geom.tank_volume_ratio * pi_over_nt


def k_for_zeta_a(geom: RigGeometry, zeta_a: float | np.ndarray) -> np.ndarray:
    """The k that comes with zeta_a for a fixed geometry: k = (Q2 / zeta_a)^2."""
    z = check_positive("zeta_a", zeta_a)
    return (q2_coefficient(geom) / z) ** 2


def reachable_zeta_a(
    geom: RigGeometry, pressure_min_pa: float, pressure_max_pa: float
) -> tuple[float, float]:
    """Interval (zeta_lo, zeta_hi) reachable in the pressure window; zeta_a falls as pressure rises."""
    lo_p = float(check_positive("pressure_min_pa", pressure_min_pa))
    hi_p = float(check_positive("pressure_max_pa", pressure_max_pa))
    if hi_p < lo_p:
        raise ValueError(f"pressure_max_pa ({hi_p}) must be >= pressure_min_pa ({lo_p})")
    return float(zeta_a_at_pressure(geom, hi_p)), float(zeta_a_at_pressure(geom, lo_p))


@dataclass(frozen=True)
class PressureTarget:
    """Result of inverting a zeta_a target for a pressure window."""

    zeta_a: float
    pressure_pa: float
    k: float
    reachable: bool
    reason: str  # empty when reachable


def plan_pressure_target(
    geom: RigGeometry, zeta_a: float, pressure_min_pa: float, pressure_max_pa: float
) -> PressureTarget:
    """Invert a zeta_a target and check it against the pressure window; never raises for bad targets.

    A NaN, non-positive or unreachable target gives ``reachable=False`` and a reason that names the pressure
    it would need and the reachable zeta_a interval (what the pressure controller reports on refusal).
    """
    zeta_lo, zeta_hi = reachable_zeta_a(geom, pressure_min_pa, pressure_max_pa)
    window = (
        f"reachable zeta_a is [{zeta_lo:.4g}, {zeta_hi:.4g}] for pressure "
        f"[{pressure_min_pa:.6g}, {pressure_max_pa:.6g}] Pa abs"
    )
    try:
        z = float(check_positive("target_zeta_a", zeta_a))
    except (ValueError, TypeError) as exc:
        return PressureTarget(float("nan"), float("nan"), float("nan"), False, f"{exc}; {window}")
    pressure = float(pressure_for_zeta_a(geom, z))
    k = float(k_for_zeta_a(geom, z))
    if not pressure_min_pa <= pressure <= pressure_max_pa:
        reason = f"target_zeta_a = {z:.4g} needs pressure {pressure:.6g} Pa abs; {window}"
        return PressureTarget(z, pressure, k, False, reason)
    return PressureTarget(z, pressure, k, True, "")


@dataclass(frozen=True)
class DesignPoint:
    """What reaches a target (k, zeta_a): pi/Nt, the pressure at a tank ratio, the capillary dimensions."""

    k: float
    zeta_a: float
    pi_over_nt_pa: float
    tank_volume_ratio: float
    pressure_pa: float  # pi = Nt (pi/Nt), absolute
    pipe_length_over_d4_per_m3: float  # l_pipe / d_pipe^4 that gives zeta_a at pi/Nt (eq 9)
    pipe_length_m: float  # given l_pipe
    pipe_diameter_m: float  # given d_pipe
    pipe_diameter_for_length_m: float  # d_pipe that reaches the point with the given l_pipe
    pipe_length_for_diameter_m: float  # l_pipe that reaches the point with the given d_pipe
    dashpot_n_s_per_m: float  # c_a needed
    q2: float  # zeta_a sqrt(k) of the designed geometry


def design_point(
    geom: RigGeometry,
    k: float,
    zeta_a: float,
    *,
    pipe_length_m: float | None = None,
    pipe_diameter_m: float | None = None,
    pressure_pa: float | None = None,
) -> DesignPoint:
    """Invert the design equations for a target (k, zeta_a) on the cylinder of ``geom``.

    pi/Nt = k k1 / (2 n s^2 / v_c) (eq 4); l/d^4 = zeta_a sqrt(pi/Nt) / Q1 (eq 9). Gives d_pipe for the
    given l_pipe and l_pipe for the given d_pipe (defaults: those of ``geom``), and the pressure at the
    geometry's Nt, or the Nt for ``pressure_pa`` when given.
    """
    k_ = float(check_positive("k", k))
    z = float(check_positive("zeta_a", zeta_a))
    length = float(
        check_positive("pipe_length_m", geom.pipe_length_m if pipe_length_m is None else pipe_length_m)
    )
    diameter = float(
        check_positive(
            "pipe_diameter_m", geom.pipe_diameter_m if pipe_diameter_m is None else pipe_diameter_m
        )
    )
    pi_over_nt = k_ * geom.spring_rate_n_per_m / spring_per_pi_over_nt_m(geom)
    if pressure_pa is None:
        nt, pressure = geom.tank_volume_ratio, geom.tank_volume_ratio * pi_over_nt
    else:
        pressure = float(check_positive("pressure_pa", pressure_pa))
        nt = pressure / pi_over_nt
    l_over_d4 = z * math.sqrt(pi_over_nt) / q1_coefficient(geom)
    return DesignPoint(
        k=k_,
        zeta_a=z,
        pi_over_nt_pa=pi_over_nt,
        tank_volume_ratio=nt,
        pressure_pa=pressure,
        pipe_length_over_d4_per_m3=l_over_d4,
        pipe_length_m=length,
        pipe_diameter_m=diameter,
        pipe_diameter_for_length_m=(length / l_over_d4) ** 0.25,
        pipe_length_for_diameter_m=l_over_d4 * diameter**4,
        dashpot_n_s_per_m=2.0 * z * math.sqrt(k_) * math.sqrt(geom.spring_rate_n_per_m * geom.sprung_mass_kg),
        q2=z * math.sqrt(k_),
    )
