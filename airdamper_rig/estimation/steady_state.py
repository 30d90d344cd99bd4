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

from airdamper_rig.estimation.sinefit import Modulation, as_stream, fit_blocks, n_parameters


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
    modulations: tuple[Modulation | None, Modulation | None] = (None, None),
) -> CycleEstimates:
    """Fit every block of whole cycles in [t_start, t_end]; blocks hold enough samples for the fit.
    ``modulations`` (u, x) are the known drive terms of a transient-aware fit, applied in every block."""
    tu, u = as_stream(tu, u)
    tx, x = as_stream(tx, x)
    if not (math.isfinite(frequency_hz) and frequency_hz > 0) or harmonics < 1:
        raise ValueError(f"need frequency_hz > 0 and harmonics >= 1, got {frequency_hz} and {harmonics}")
    frequency_hz = float(frequency_hz)
    period = 1.0 / frequency_hz
    n_cycles = math.floor((t_end_s - t_start_s) * frequency_hz + 1e-9)
    rate = min(_rate_hz(tu), _rate_hz(tx))
    needed = 3 * n_parameters(harmonics)
    per_block = max(1, math.ceil(needed / max(rate * period, 1e-9)))
    t_ref = float(0.5 * (t_start_s + t_end_s))
    k = np.arange(0, n_cycles - per_block + 1, per_block)
    lo, hi = t_start_s + k * period, t_start_s + (k + per_block) * period
    u0, u1 = np.searchsorted(tu, lo), np.searchsorted(tu, hi)
    x0, x1 = np.searchsorted(tx, lo), np.searchsorted(tx, hi)
    ok = (u1 - u0 >= needed) & (x1 - x0 >= needed)  # a gap: too few samples in a block
    fu = fit_blocks(tu, u, u0[ok], u1[ok], frequency_hz, t_ref, harmonics, modulations[0])
    fx = fit_blocks(tx, x, x0[ok], x1[ok], frequency_hz, t_ref, harmonics, modulations[1])
    ratio = fx.amplitude_m / fu.amplitude_m  # as sinefit.transfer
    rel_std = np.sqrt(fx.amplitude_var_m2 / fx.amplitude_m**2 + fu.amplitude_var_m2 / fu.amplitude_m**2)
    phase = -((-(fx.phase_rad - fu.phase_rad) + math.pi) % (2.0 * math.pi) - math.pi)
    arr = np.column_stack(
        [
            0.5 * (lo[ok] + hi[ok]),
            np.log(ratio),
            phase,
            rel_std,
            np.sqrt(fu.phase_var_rad2 + fx.phase_var_rad2),
            fu.amplitude_m,
        ]
    )
    if arr.shape[0] > 1:  # unwrap the phase around the first block
        arr[:, 2] = arr[0, 2] + np.angle(np.exp(1j * (arr[:, 2] - arr[0, 2])))
    return CycleEstimates(*(arr[:, i] for i in range(6)))


def _rate_hz(t: np.ndarray) -> float:
    if t.size < 2 or t[-1] <= t[0]:
        return 0.0
    return (t.size - 1) / float(t[-1] - t[0])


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
