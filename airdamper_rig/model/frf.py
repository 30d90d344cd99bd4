"""Complex base-to-sprung-mass FRFs X1/U in dimensionless form (s = j lambda, stiffness in k1 units).

Every model is the SDOF mass on k1 || c1 plus an element of dimensionless impedance Z(s), base to mass:
  X1/U = (1 + 2 zeta1 s + Z) / (1 + 2 zeta1 s + Z + s^2).
- case 1 (no damper): Z = 0 (paper eq 14);
- paper (Maxwell, k_a in series with c_a): Z = s alpha k / (k + s alpha), alpha = 2 sqrt(k) zeta_a;
- physical (three-element): cylinder spring K_c = Nt k in series with (k || s alpha):
  Z = K_c (k + s alpha) / (K_c + k + s alpha).
"""

from __future__ import annotations

import numpy as np

from airdamper_rig.model.geometry import check_finite, check_non_negative, check_positive


def _s(frequency_ratio: float | np.ndarray) -> np.ndarray:
    return 1j * check_non_negative("frequency_ratio", frequency_ratio)


def transmissibility_with_element(
    frequency_ratio: float | np.ndarray, element_impedance: complex | np.ndarray, zeta1: float
) -> np.ndarray:
    """X1/U for a dimensionless element impedance Z(j lambda) in parallel with k1 and c1."""
    s = _s(frequency_ratio)
    z1 = float(check_non_negative("zeta1", zeta1))
    support = 1.0 + 2.0 * z1 * s + element_impedance
    return np.asarray(support / (support + s * s))


def frf_case1(frequency_ratio: float | np.ndarray, zeta1: float) -> np.ndarray:
    """X1/U without the air damper (paper eq 14)."""
    return transmissibility_with_element(frequency_ratio, 0.0, zeta1)


def maxwell_impedance(
    frequency_ratio: float | np.ndarray, k: float | np.ndarray, zeta_a: float | np.ndarray
) -> np.ndarray:
    """Z of the paper's Maxwell element (k_a in series with c_a), in k1 units."""
    s = _s(frequency_ratio)
    k_, z_ = _check_damper(k, zeta_a)
    alpha = 2.0 * np.sqrt(k_) * z_
    return np.asarray(s * alpha * k_ / (k_ + s * alpha))


def three_element_impedance(
    frequency_ratio: float | np.ndarray,
    k: float | np.ndarray,
    zeta_a: float | np.ndarray,
    tank_volume_ratio: float | np.ndarray,
) -> np.ndarray:
    """Z of the physical damper: cylinder spring (Nt k) in series with (tank spring k || dashpot)."""
    s = _s(frequency_ratio)
    k_, z_ = _check_damper(k, zeta_a)
    nt = check_positive("tank_volume_ratio", tank_volume_ratio)
    alpha = 2.0 * np.sqrt(k_) * z_
    tank_branch = k_ + s * alpha
    cylinder = nt * k_
    return np.asarray(cylinder * tank_branch / (cylinder + tank_branch))


def frf_maxwell(
    frequency_ratio: float | np.ndarray, k: float | np.ndarray, zeta_a: float | np.ndarray, zeta1: float
) -> np.ndarray:
    """X1/U with the paper's Maxwell air damper (corrected eq 12-13)."""
    return transmissibility_with_element(
        frequency_ratio, maxwell_impedance(frequency_ratio, k, zeta_a), zeta1
    )


def frf_three_element(
    frequency_ratio: float | np.ndarray,
    k: float | np.ndarray,
    zeta_a: float | np.ndarray,
    zeta1: float,
    tank_volume_ratio: float | np.ndarray,
) -> np.ndarray:
    """X1/U with the physically correct three-element air damper."""
    z = three_element_impedance(frequency_ratio, k, zeta_a, tank_volume_ratio)
    return transmissibility_with_element(frequency_ratio, z, zeta1)


def mt1_eq15_corrected(
    frequency_ratio: float | np.ndarray, k: float, zeta_a: float, zeta1: float
) -> np.ndarray:
    """|X1/U| by the paper's eq 15 with its two typos fixed (a2 = 2 zeta1, delta = sqrt(k) / (2 zeta_a))."""
    return _mt1_eq15(frequency_ratio, k, zeta_a, zeta1, printed=False)


def mt1_eq15_printed(
    frequency_ratio: float | np.ndarray, k: float, zeta_a: float, zeta1: float
) -> np.ndarray:
    """|X1/U| by eq 15 as printed (a2 = 2 (zeta1 + sqrt(k) zeta_a), delta = sqrt(k) / zeta_a): wrong."""
    return _mt1_eq15(frequency_ratio, k, zeta_a, zeta1, printed=True)


def _mt1_eq15(
    frequency_ratio: float | np.ndarray, k: float, zeta_a: float, zeta1: float, *, printed: bool
) -> np.ndarray:
    lam = check_non_negative("frequency_ratio", frequency_ratio)
    k_, z_ = _check_damper(k, zeta_a)
    z1 = float(check_non_negative("zeta1", zeta1))
    delta = np.sqrt(k_) / z_ if printed else np.sqrt(k_) / (2.0 * z_)
    a2 = 2.0 * (z1 + np.sqrt(k_) * z_) if printed else 2.0 * z1
    a0, a1 = delta, 2.0 * z1 * delta + 1.0 + k_
    b0, b1, b2, b3 = delta, 2.0 * z1 * delta + 1.0 + k_, delta + 2.0 * z1, 1.0
    num = (a0 - a2 * lam**2) ** 2 + (a1 * lam) ** 2
    den = (b0 - b2 * lam**2) ** 2 + (b1 * lam - b3 * lam**3) ** 2
    return np.asarray(np.sqrt(num / den))


MODELS = ("case1", "paper", "physical")


def frf_model(
    model: str,
    frequency_ratio: float | np.ndarray,
    k: float | np.ndarray,
    zeta_a: float | np.ndarray,
    zeta1: float,
    tank_volume_ratio: float | np.ndarray | None = None,
) -> np.ndarray:
    """X1/U by model name: "case1" (no damper), "paper" (Maxwell), "physical" (three-element, needs Nt)."""
    if model == "case1":
        return frf_case1(frequency_ratio, zeta1)
    if model == "paper":
        return frf_maxwell(frequency_ratio, k, zeta_a, zeta1)
    if model == "physical":
        if tank_volume_ratio is None:
            raise ValueError("tank_volume_ratio is required for model 'physical'")
        return frf_three_element(frequency_ratio, k, zeta_a, zeta1, tank_volume_ratio)
    raise ValueError(f"model must be one of {MODELS}, got {model!r}")


def magnitude_and_phase_deg(frf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|H| and phase of H in degrees (sprung mass relative to base; negative = lagging)."""
    return np.abs(frf), np.degrees(np.angle(frf))


def _check_damper(k: float | np.ndarray, zeta_a: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return check_positive("k", k), check_positive("zeta_a", check_finite("zeta_a", zeta_a))
