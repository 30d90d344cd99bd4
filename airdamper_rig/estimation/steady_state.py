"""Steady-state test: per-cycle fits of x over u show no trend and no scatter beyond their own noise.

A transient after a frequency step rings at the damped natural frequency, so per-cycle estimates of
ln(A_x/A_u) and of the phase either trend (decay) or beat. Each per-cycle value carries its fit variance plus
a floor ``tolerance**2`` (a relative change that small is harmless); the window is steady when both the
weighted linear trend and the chi-square about the weighted mean are within ``z`` standard deviations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from airdamper_rig.estimation.sinefit import fit_sine, n_parameters, transfer


@dataclass(frozen=True)
class CycleEstimates:
    """Per-block (one or a few cycles) transfer estimates on a common phase reference."""

    t_mid_s: np.ndarray
    log_ratio: np.ndarray
    phase_rad: np.ndarray
    log_ratio_std: np.ndarray
    phase_std_rad: np.ndarray
    base_amplitude_m: np.ndarray


@dataclass(frozen=True)
class SteadyState:
    """Outcome of the test; ``reason`` says what failed (empty when steady)."""

    steady: bool
    n_blocks: int
    trend_z: float  # largest |slope| / its std over log-ratio and phase
    chi2_per_dof: float  # largest of the two
    reason: str


def cycle_estimates(
    tu: np.ndarray,
    u: np.ndarray,
    tx: np.ndarray,
    x: np.ndarray,
    frequency_hz: float,
    t_start_s: float,
    t_end_s: float,
    harmonics: int = 5,
) -> CycleEstimates:
    """Fit every block of whole cycles in [t_start, t_end]; blocks hold enough samples for the fit."""
    period = 1.0 / frequency_hz
    n_cycles = math.floor((t_end_s - t_start_s) * frequency_hz + 1e-9)
    rate = min(_rate_hz(tu), _rate_hz(tx))
    needed = 3 * n_parameters(harmonics)
    per_block = max(1, math.ceil(needed / max(rate * period, 1e-9)))
    t_ref = 0.5 * (t_start_s + t_end_s)
    rows = []
    for k in range(0, n_cycles - per_block + 1, per_block):
        lo, hi = t_start_s + k * period, t_start_s + (k + per_block) * period
        su, sx = _select(tu, lo, hi), _select(tx, lo, hi)
        if su.stop - su.start < needed or sx.stop - sx.start < needed:
            continue  # a gap: too few samples in this block
        fu = fit_sine(tu[su], u[su], frequency_hz, t_ref, harmonics)
        fx = fit_sine(tx[sx], x[sx], frequency_hz, t_ref, harmonics)
        tr = transfer(fu, fx)
        rows.append(
            (
                0.5 * (lo + hi),
                math.log(tr.ratio),
                tr.phase_rad,
                tr.ratio_std / tr.ratio,
                tr.phase_std_rad,
                fu.amplitude_m,
            )
        )
    arr = np.array(rows, dtype=float).reshape(-1, 6)
    if arr.shape[0] > 1:  # unwrap the phase around the first block
        arr[:, 2] = arr[0, 2] + np.angle(np.exp(1j * (arr[:, 2] - arr[0, 2])))
    return CycleEstimates(*(arr[:, i] for i in range(6)))


def _rate_hz(t: np.ndarray) -> float:
    if t.size < 2 or t[-1] <= t[0]:
        return 0.0
    return (t.size - 1) / float(t[-1] - t[0])


def _select(t: np.ndarray, lo: float, hi: float) -> slice:
    return slice(int(np.searchsorted(t, lo)), int(np.searchsorted(t, hi)))


def _trend_and_chi2(t: np.ndarray, y: np.ndarray, var: np.ndarray) -> tuple[float, float]:
    w = 1.0 / var
    mean = np.sum(w * y) / np.sum(w)
    chi2 = float(np.sum(w * (y - mean) ** 2) / (y.size - 1))
    tc = t - np.sum(w * t) / np.sum(w)
    sxx = np.sum(w * tc**2)
    slope = np.sum(w * tc * (y - mean)) / sxx
    return float(abs(slope) * math.sqrt(sxx)), chi2


def steady_state_test(
    estimates: CycleEstimates, tolerance: float = 1e-3, z: float = 3.0, min_blocks: int = 4
) -> SteadyState:
    """Steady when trend and scatter of per-cycle ln ratio and phase are within their noise (plus floor)."""
    n = estimates.t_mid_s.size
    if n < min_blocks:
        return SteadyState(False, n, math.nan, math.nan, f"only {n} usable cycle blocks (need {min_blocks})")
    trend_z, chi2 = 0.0, 0.0
    for y, s in (
        (estimates.log_ratio, estimates.log_ratio_std),
        (estimates.phase_rad, estimates.phase_std_rad),
    ):
        tz, c2 = _trend_and_chi2(estimates.t_mid_s, y, s**2 + tolerance**2)
        trend_z, chi2 = max(trend_z, tz), max(chi2, c2)
    chi2_limit = 1.0 + z * math.sqrt(2.0 / (n - 1))
    if trend_z > z:
        return SteadyState(False, n, trend_z, chi2, f"trend of {trend_z:.1f} sigma across cycles")
    if chi2 > chi2_limit:
        return SteadyState(False, n, trend_z, chi2, f"cycle scatter chi2/dof {chi2:.2f} > {chi2_limit:.2f}")
    return SteadyState(True, n, trend_z, chi2, "")
