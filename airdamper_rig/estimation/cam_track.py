"""What the cam speed samples say, whatever the drive: mean frequency over whole periods, noise, arrival.

A real cam's reported speed carries what the sim's does not: white noise per message (a speed computed from
encoder counts), count quantisation, and ripple at the cam frequency and twice it (load torque over the
revolution, eccentric pulleys). A per-sample test against a fixed threshold fails on all of them. Here:
- the **period mean**: the time-weighted mean of the speed over one cam period, which cancels ripple at the
  cam frequency and its harmonics exactly and averages the noise;
- the **noise** per sample, from the first differences of what a fit of offset, trend and ripple leaves
  (differences see the white noise and hardly a smooth misfit, as the estimator's kappa does);
- the **arrival**: the start of the stretch, reaching the newest sample, over which every period mean lies
  within a tolerance of the final frequency, the tolerance being ``floor_hz`` or the period means' own noise,
  whichever is larger. No shape of the approach is assumed: a linear ramp, a first-order lag and an
  overshooting speed loop all arrive where their period means stop moving.
All times in s, frequencies in Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TOLERANCE_SIGMA = 4.5  # a period mean this many of its standard deviations off final has not arrived
MIN_SAMPLES = 5


@dataclass(frozen=True)
class CamArrival:
    """The cam's approach to a speed judged from its samples.

    ``final_hz``: mean frequency since the arrival; ``noise_hz``: white noise per sample; ``tolerance_hz``:
    the band the period means kept; ``arrived_s``: where the steady stretch that reaches the newest sample
    starts (NaN: no whole period of data yet, or the speed still moves: ``unsettled`` says how much)."""

    final_hz: float
    noise_hz: float
    tolerance_hz: float
    arrived_s: float
    unsettled: str = ""

    @property
    def arrived(self) -> bool:
        return math.isfinite(self.arrived_s)


def _cumulative_integral(t: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Trapezoidal integral of f from t[0] to each sample [Hz s]."""
    out = np.zeros(t.size)
    np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t), out=out[1:])
    return out


def window_means(t: np.ndarray, f: np.ndarray, starts: np.ndarray, width_s: float) -> np.ndarray:
    """Time-weighted mean of the piecewise-linear f over [a, a + width_s] for each a of ``starts`` (all
    inside [t[0], t[-1] - width_s])."""
    integral = _cumulative_integral(t, f)
    lo = np.interp(starts, t, integral)
    hi = np.interp(starts + width_s, t, integral)
    return np.asarray((hi - lo) / width_s, dtype=float)


def white_noise_hz(t: np.ndarray, f: np.ndarray, frequency_hz: float) -> float:
    """Noise per sample: rms first difference / sqrt(2) of the residual of f on offset, trend and ripple
    at the cam frequency and twice it, and at least the quantisation's q / sqrt(12) (0 with fewer samples
    than MIN_SAMPLES + columns)."""
    columns = _ripple_columns(t, frequency_hz)
    if t.size < MIN_SAMPLES + columns.shape[1]:
        return 0.0
    coef, *_ = np.linalg.lstsq(columns, f, rcond=None)
    resid = f - columns @ coef
    return max(float(math.sqrt(np.mean(np.diff(resid) ** 2) / 2.0)), quantum_hz(f) / math.sqrt(12.0))


def quantum_hz(f: np.ndarray) -> float:
    """The speed's quantisation step when it is coarse enough to show (over a quarter of the successive
    samples equal: a slow speed read in whole counts); 0 otherwise. Differences of a quantised slow signal
    are mostly 0, so they say nothing of its q^2 / 12 of staircase error: this does."""
    steps = np.abs(np.diff(f))
    if not steps.size:
        return 0.0
    moved = steps[steps > 1e-9 * float(np.max(np.abs(f)))]
    if moved.size > 0.75 * steps.size or not moved.size:
        return 0.0
    return float(np.percentile(moved, 10.0))


def _ripple_columns(t: np.ndarray, frequency_hz: float) -> np.ndarray:
    tau = t - 0.5 * (t[0] + t[-1])
    w = 2.0 * math.pi * frequency_hz
    return np.column_stack(
        [np.ones_like(tau), tau, np.cos(w * tau), np.sin(w * tau), np.cos(2 * w * tau), np.sin(2 * w * tau)]
    )


def mean_between(t: np.ndarray, f: np.ndarray, t0_s: float, t1_s: float) -> float:
    """Time-weighted mean of f over [t0_s, t1_s] (inside the samples; f at t0_s when the span is empty)."""
    if t1_s <= t0_s:
        return float(np.interp(t0_s, t, f))
    return float(window_means(t, f, np.array([t0_s]), t1_s - t0_s)[0])


def band(t: np.ndarray, f: np.ndarray, frequency_hz: float, floor_hz: float) -> tuple[float, float]:
    """(noise per sample, tolerance) [Hz] for the period means at ``frequency_hz``: the noise from the
    newest two periods (at least 1 s), the tolerance the larger of ``floor_hz`` and TOLERANCE_SIGMA
    standard deviations of the difference of two period means."""
    recent = t >= t[-1] - max(2.0 / frequency_hz, 1.0)
    noise = white_noise_hz(t[recent], f[recent], frequency_hz)
    spacing = (t[-1] - t[0]) / max(t.size - 1, 1)
    spread = noise * math.sqrt(min(1.0, spacing * frequency_hz))
    return noise, max(floor_hz, TOLERANCE_SIGMA * math.sqrt(2.0) * spread)


def cam_arrival(t: np.ndarray, f: np.ndarray, frequency_hz: float, floor_hz: float) -> CamArrival:
    """Where the cam arrived at its speed (see the module doc). ``t``, ``f``: the cam samples since the
    step (ascending times); ``frequency_hz``: its approximate frequency (for the period and the ripple);
    ``floor_hz``: the smallest tolerance (the period means' noise can widen it)."""
    period = 1.0 / frequency_hz
    if t.size < MIN_SAMPLES or t[-1] - t[0] < period:
        return CamArrival(frequency_hz, math.nan, math.nan, math.nan, "less than a cam period of data")
    starts = t[t <= t[-1] - period]
    means = window_means(t, f, starts, period)
    noise, tolerance = band(t, f, frequency_hz, floor_hz)
    final = float(means[-1])
    arrived = math.nan
    for _ in range(2):  # the final frequency from the newest period, then from the whole steady stretch
        off = np.flatnonzero(np.abs(means - final) > tolerance)
        if off.size and off[-1] == means.size - 1:
            moved = float(means[-1] - final)
            return CamArrival(
                final, noise, tolerance, math.nan, _unsettled("its last period", moved, tolerance)
            )
        arrived = float(starts[off[-1] + 1]) if off.size else float(t[0])
        final = mean_between(t, f, arrived, float(t[-1]))
    while (trend := _trend_hz(t, f, arrived, frequency_hz, noise)) > tolerance:  # creeping: later, until flat
        arrived = 0.5 * (arrived + float(t[-1]))
        if t[-1] - arrived < period:
            return CamArrival(final, noise, tolerance, math.nan, _unsettled("a trend", trend, tolerance))
        final = mean_between(t, f, arrived, float(t[-1]))
    return CamArrival(final, noise, tolerance, arrived)


def _unsettled(what: str, moved_hz: float, tolerance_hz: float) -> str:
    return (
        f"cam speed not steady: {what} moved it by {abs(moved_hz):.2g} Hz (tolerance {tolerance_hz:.2g} Hz)"
    )


def _trend_hz(t: np.ndarray, f: np.ndarray, from_s: float, frequency_hz: float, noise_hz: float) -> float:
    """How far the speed's linear trend (beside offset and ripple) moves it across [from_s, t[-1]], less
    TOLERANCE_SIGMA of its own standard deviation (0 when that is negative or too few samples)."""
    keep = t >= from_s
    columns = _ripple_columns(t[keep], frequency_hz)
    if int(np.count_nonzero(keep)) < MIN_SAMPLES + columns.shape[1]:
        return 0.0
    coef, *_ = np.linalg.lstsq(columns, f[keep], rcond=None)
    span = float(t[-1] - t[keep][0])
    std = noise_hz * math.sqrt(max(float(np.linalg.pinv(columns.T @ columns)[1, 1]), 0.0))
    return max(abs(float(coef[1])) * span - TOLERANCE_SIGMA * std * span, 0.0)


def steady_until_s(
    t: np.ndarray, f: np.ndarray, from_s: float, final_hz: float, tolerance_hz: float
) -> float:
    """Where the stretch at ``final_hz`` that starts at ``from_s`` ends: the end of the last period window
    (from ``from_s`` on) whose mean stays within ``tolerance_hz`` of it before the first one that does not
    (the newest sample when none leaves; ``from_s`` when the data hold no whole period after it)."""
    period = 1.0 / final_hz
    starts = t[(t >= from_s) & (t <= t[-1] - period)]
    if not starts.size:
        return from_s
    off = np.flatnonzero(np.abs(window_means(t, f, starts, period) - final_hz) > tolerance_hz)
    if not off.size:
        return float(t[-1])
    return float(starts[off[0] - 1] + period) if off[0] > 0 else float(starts[0])


def centred_means(t: np.ndarray, f: np.ndarray, period_s: float) -> np.ndarray:
    """Period means centred on each sample (the sample itself where a whole period does not fit)."""
    half = 0.5 * period_s
    inside = (t - half >= t[0]) & (t + half <= t[-1]) if t.size else np.zeros(0, dtype=bool)
    out = f.astype(float).copy()
    if inside.any():
        out[inside] = window_means(t, f, t[inside] - half, period_s)
    return out
