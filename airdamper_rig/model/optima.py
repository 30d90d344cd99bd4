"""Optimal air damping: the paper's lambda = 1 criterion (closed form), H-infinity (peak-minimising) tuning,
and the best operating pressure of a fixed geometry, where k and zeta_a move together (zeta_a sqrt(k) = Q2).

Models (``model`` argument): "paper" = Maxwell element (k_a in series with c_a); "physical" = three-element
device (cylinder spring Nt k in series with k || c_a), which needs ``tank_volume_ratio``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from airdamper_rig.model import damper, frf
from airdamper_rig.model.geometry import RigGeometry, check_non_negative, check_positive

TABLE3_K: tuple[float, ...] = (0.025, 0.05, 0.075, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
"""The twelve air spring rate ratios k of the paper's Table 3."""

PEAK_SEARCH_LAMBDA_MAX = 6.0
_PEAK_GRID_POINTS = 1201
_LOG_XATOL = 1e-10
CRITERIA = ("lambda1", "hinf")
DAMPER_MODELS = ("paper", "physical")
ZETA_A_SEARCH_RANGE = (1e-4, 1e3)


@dataclass(frozen=True)
class HinfOptimum:
    """Peak-minimising tuning for one k: zeta_a_opt and the peak |X1/U| it leaves, at lambda_peak."""

    k: float
    zeta_a_opt: float
    peak_mt1: float
    lambda_peak: float


@dataclass(frozen=True)
class PressureOptimum:
    """Best operating pressure of a fixed geometry inside a pressure window, for one criterion."""

    criterion: str  # "lambda1" (minimum Mt1 at lambda = 1) or "hinf" (minimum peak Mt1)
    model: str
    pressure_pa: float
    k: float
    zeta_a: float
    mt1_at_lambda1: float
    peak_mt1: float
    lambda_peak: float
    at_window_edge: bool  # True when the optimum is pinned to pressure_min_pa or pressure_max_pa


def zeta_a_opt_lambda1(k: float | np.ndarray, zeta1: float) -> np.ndarray:
    """Closed-form zeta_a minimising the paper-model Mt1 at lambda = 1 (docs/physics.md), vectorised over k.

    a = k - 8 zeta1^2;  zeta_a_opt = sqrt(k) [a + sqrt(a^2 + 16 zeta1^2 (1 + 2k))] / (8 zeta1 (1 + 2k)).
    """
    k_ = check_positive("k", k)
    z1 = float(check_positive("zeta1", zeta1))
    a = k_ - 8.0 * z1**2
    return np.asarray(
        np.sqrt(k_) * (a + np.sqrt(a**2 + 16.0 * z1**2 * (1.0 + 2.0 * k_))) / (8.0 * z1 * (1.0 + 2.0 * k_))
    )


def mt1_min_lambda1(k: float | np.ndarray, zeta1: float) -> np.ndarray:
    """Mt1 at lambda = 1 with the closed-form optimum zeta_a (Table 3's Mt1_min), vectorised over k."""
    return np.asarray(np.abs(frf.frf_maxwell(1.0, k, zeta_a_opt_lambda1(k, zeta1), zeta1)))


def zeta_a_opt_lambda1_numeric(
    k: float, zeta1: float, *, model: str = "paper", tank_volume_ratio: float | None = None
) -> float:
    """zeta_a minimising Mt1 at lambda = 1 by a bounded search over log zeta_a in ZETA_A_SEARCH_RANGE.

    Raises ValueError when the minimum lies on the edge of the range (e.g. zeta1 = 0: zeta_a_opt -> inf).
    """
    _check_model_args(model, tank_volume_ratio)
    k_ = float(check_positive("k", k))

    def objective(log_z: float) -> float:
        return float(np.abs(frf.frf_model(model, 1.0, k_, math.exp(log_z), zeta1, tank_volume_ratio)))

    lo, hi = math.log(ZETA_A_SEARCH_RANGE[0]), math.log(ZETA_A_SEARCH_RANGE[1])
    log_z = _grid_then_refine(objective, lo, hi, 41)
    if math.isclose(log_z, lo, abs_tol=1e-6) or math.isclose(log_z, hi, abs_tol=1e-6):
        raise ValueError(
            f"Mt1 at lambda = 1 has no minimum for zeta_a in {ZETA_A_SEARCH_RANGE} "
            f"(k = {k_}, zeta1 = {zeta1}, model {model})"
        )
    return math.exp(log_z)


def peak_transmissibility(
    k: float,
    zeta_a: float,
    zeta1: float,
    *,
    model: str = "paper",
    tank_volume_ratio: float | None = None,
    lambda_max: float | None = None,
) -> tuple[float, float]:
    """(peak |X1/U|, lambda at the peak) for 0 <= lambda <= lambda_max: dense grid, then a bounded refinement.

    The default lambda_max lies well above the stiffest undamped resonance the model can have
    (sqrt(1 + k) for the Maxwell element, sqrt(1 + k + Nt k) for the three-element device).
    """
    _check_model_args(model, tank_volume_ratio, frf.MODELS)
    lam_max = default_lambda_max(k, model, tank_volume_ratio) if lambda_max is None else lambda_max
    lam_max = float(check_positive("lambda_max", lam_max))
    grid = _peak_grid(lam_max)
    mag = np.abs(frf.frf_model(model, grid, k, zeta_a, zeta1, tank_volume_ratio))
    i = int(np.argmax(mag))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]

    def negative(lam: float) -> float:
        return -float(np.abs(frf.frf_model(model, lam, k, zeta_a, zeta1, tank_volume_ratio)))

    res = minimize_scalar(negative, bounds=(lo, hi), method="bounded", options={"xatol": 1e-10})
    if -res.fun >= mag[i]:
        return float(-res.fun), float(res.x)
    return float(mag[i]), float(grid[i])


def default_lambda_max(k: float, model: str = "paper", tank_volume_ratio: float | None = None) -> float:
    """Upper end of the peak search: 3x the stiffest undamped resonance of the model, at least 6."""
    if model == "case1":
        return PEAK_SEARCH_LAMBDA_MAX
    k_ = float(check_positive("k", k))
    stiffest = (
        1.0 + k_ + (k_ * float(tank_volume_ratio) if model == "physical" and tank_volume_ratio else 0.0)
    )
    return max(PEAK_SEARCH_LAMBDA_MAX, 3.0 * math.sqrt(stiffest))


def _peak_grid(lambda_max: float) -> np.ndarray:
    fine = np.linspace(0.0, min(3.0, lambda_max), _PEAK_GRID_POINTS)
    if lambda_max <= 3.0:
        return fine
    return np.concatenate([fine, np.geomspace(3.0, lambda_max, 400)[1:]])


def hinf_seed_zeta_a(k: float | np.ndarray) -> np.ndarray:
    """Start for the H-infinity search: the zeta1 = 0 fixed-point estimate sqrt(2(k+2)) sqrt(k) / (4(k+1))."""
    k_ = check_positive("k", k)
    return np.asarray(np.sqrt(2.0 * (k_ + 2.0)) * np.sqrt(k_) / (4.0 * (k_ + 1.0)))


def hinf_optimum(
    k: float, zeta1: float, *, model: str = "paper", tank_volume_ratio: float | None = None
) -> HinfOptimum:
    """zeta_a minimising the peak of |X1/U| over lambda for a given k (minimax, seeded at the fixed point).

    A coarse log grid from seed/100 to 100 seed (widened while the best point sits on its edge) guards
    against a second local minimum; a bounded search between the grid neighbours then refines it.
    """
    _check_model_args(model, tank_volume_ratio)
    k_ = float(check_positive("k", k))
    check_non_negative("zeta1", zeta1)
    seed = float(hinf_seed_zeta_a(k_))

    def peak_of(log_z: float) -> float:
        return peak_transmissibility(
            k_, math.exp(log_z), zeta1, model=model, tank_volume_ratio=tank_volume_ratio
        )[0]

    lo, hi = math.log(seed / 100.0), math.log(seed * 100.0)
    for _ in range(4):
        log_z = _grid_then_refine(peak_of, lo, hi, 61)
        if not (math.isclose(log_z, lo, abs_tol=1e-6) or math.isclose(log_z, hi, abs_tol=1e-6)):
            break
        lo, hi = lo - math.log(100.0), hi + math.log(100.0)
    zeta_opt = math.exp(log_z)
    peak, lam_peak = peak_transmissibility(
        k_, zeta_opt, zeta1, model=model, tank_volume_ratio=tank_volume_ratio
    )
    return HinfOptimum(k=k_, zeta_a_opt=zeta_opt, peak_mt1=peak, lambda_peak=lam_peak)


def best_pressure(
    geom: RigGeometry,
    pressure_min_pa: float,
    pressure_max_pa: float,
    *,
    criterion: str = "hinf",
    model: str = "paper",
) -> PressureOptimum:
    """Best absolute operating pressure [Pa] of a FIXED geometry in [pressure_min_pa, pressure_max_pa].

    k rises and zeta_a falls with pressure (zeta_a sqrt(k) = Q2), so there is one best compromise:
    criterion "lambda1" minimises Mt1 at lambda = 1, "hinf" minimises the peak of Mt1 over lambda.
    """
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    nt = geom.tank_volume_ratio if model == "physical" else None
    _check_model_args(model, nt)
    lo = float(check_positive("pressure_min_pa", pressure_min_pa))
    hi = float(check_positive("pressure_max_pa", pressure_max_pa))
    if hi < lo:
        raise ValueError(f"pressure_max_pa ({hi}) must be >= pressure_min_pa ({lo})")
    zeta1 = geom.system_damping_ratio

    def objective(log_p: float) -> float:
        props = damper.damper_properties(geom, math.exp(log_p))
        k, zeta_a = float(props.k), float(props.zeta_a)
        if criterion == "lambda1":
            return float(np.abs(frf.frf_model(model, 1.0, k, zeta_a, zeta1, nt)))
        return peak_transmissibility(k, zeta_a, zeta1, model=model, tank_volume_ratio=nt)[0]

    log_p = math.log(lo) if hi == lo else _grid_then_refine(objective, math.log(lo), math.log(hi), 33)
    pressure = math.exp(log_p)
    props = damper.damper_properties(geom, pressure)
    k, zeta_a = float(props.k), float(props.zeta_a)
    peak, lam_peak = peak_transmissibility(k, zeta_a, zeta1, model=model, tank_volume_ratio=nt)
    edge = math.isclose(pressure, lo, rel_tol=1e-6) or math.isclose(pressure, hi, rel_tol=1e-6)
    return PressureOptimum(
        criterion=criterion,
        model=model,
        pressure_pa=pressure,
        k=k,
        zeta_a=zeta_a,
        mt1_at_lambda1=float(np.abs(frf.frf_model(model, 1.0, k, zeta_a, zeta1, nt))),
        peak_mt1=peak,
        lambda_peak=lam_peak,
        at_window_edge=edge,
    )


def _check_model_args(
    model: str, tank_volume_ratio: float | None, allowed: tuple[str, ...] = DAMPER_MODELS
) -> None:
    if model not in allowed:
        raise ValueError(f"model must be one of {allowed}, got {model!r}")
    if model == "physical" and tank_volume_ratio is None:
        raise ValueError("tank_volume_ratio is required for model 'physical'")


def _grid_then_refine(objective: Callable[[float], float], lo: float, hi: float, n: int) -> float:
    """Argmin of a 1-D objective on [lo, hi]: coarse grid, then bounded Brent search around the best point."""
    grid = np.linspace(lo, hi, n)
    values = np.array([objective(x) for x in grid])
    i = int(np.argmin(values))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, n - 1)]
    res = minimize_scalar(objective, bounds=(a, b), method="bounded", options={"xatol": _LOG_XATOL})
    return float(res.x) if res.fun <= values[i] else float(grid[i])
