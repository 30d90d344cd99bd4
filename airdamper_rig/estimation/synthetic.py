"""Synthetic LVDT records with known truth, for the estimator's tests and benchmarks (pure numpy/scipy).

Two boards sample on their own clocks (different rates, offsets, optional dropped-sample gaps); each sample
gets white noise, a slow drift, harmonics, and 12-bit quantisation (LSB 50 mm / 4096 = 12.2 um).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

LVDT_LSB_M = 50e-3 / 4096
"""12-bit ADC over +/-25 mm [m]."""


@dataclass(frozen=True)
class StreamSpec:
    """How one board samples and what it adds to the true signal."""

    rate_hz: float = 500.0
    clock_offset_s: float = 0.0  # first sample instant after the record start [s]
    clock_drift_ppm: float = 0.0  # board clock rate error (sample period scaled by 1 + ppm 1e-6)
    noise_m: float = 7e-6  # white noise rms [m]
    lsb_m: float = LVDT_LSB_M  # quantisation step [m]; 0 = none
    drift_m_per_s: float = 0.0  # slow linear drift of the reading [m/s]
    offset_m: float = 0.0
    harmonics: dict[int, float] = field(default_factory=dict)  # h -> amplitude relative to the fundamental
    gaps_s: tuple[tuple[float, float], ...] = ()  # (start, end) intervals with no samples

    @property
    def noise_var_m2(self) -> float:
        """Effective white-noise variance: noise^2 + LSB^2 / 12 [m^2]."""
        return self.noise_m**2 + self.lsb_m**2 / 12.0


@dataclass(frozen=True)
class Record:
    """Sample times [s] and values [m] of both streams, with the truth."""

    tu: np.ndarray
    u: np.ndarray
    tx: np.ndarray
    x: np.ndarray
    frequency_hz: float
    base_amplitude_m: float
    ratio: float
    phase_rad: float
    base: StreamSpec
    sprung: StreamSpec

    def crb_rel_var(self) -> float:
        """Cramer-Rao bound of var(R)/R^2 (= var(phase) [rad^2]): 2 s_u^2/(N_u A_u^2) + 2 s_x^2/(N_x A_x^2)"""
        a_x = self.ratio * self.base_amplitude_m
        return 2.0 * self.base.noise_var_m2 / (self.tu.size * self.base_amplitude_m**2) + (
            2.0 * self.sprung.noise_var_m2 / (self.tx.size * a_x**2)
        )


def sample_times(spec: StreamSpec, t0_s: float, duration_s: float) -> np.ndarray:
    """Instants at which a board samples, in the common time base, minus its gaps."""
    period = (1.0 + 1e-6 * spec.clock_drift_ppm) / spec.rate_hz
    n = math.floor((duration_s - spec.clock_offset_s) / period)
    t = t0_s + spec.clock_offset_s + period * np.arange(n)
    for lo, hi in spec.gaps_s:
        t = t[(t < t0_s + lo) | (t >= t0_s + hi)]
    return t


def measure(
    spec: StreamSpec,
    t: np.ndarray,
    clean: np.ndarray,
    fundamental: np.ndarray,
    amp: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Add a board's harmonics (of the phase ``fundamental``, relative to amplitude ``amp`` [m]), drift,
    offset, noise and quantisation to the clean signal."""
    y = clean + spec.offset_m + spec.drift_m_per_s * (t - t[0] if t.size else t)
    for h, rel in spec.harmonics.items():
        y = y + rel * amp * np.cos(h * fundamental + 0.3 * h)
    y = y + rng.normal(0.0, spec.noise_m, t.size)
    if spec.lsb_m > 0:
        y = np.round(y / spec.lsb_m) * spec.lsb_m
    return y


def steady_record(
    rng: np.random.Generator,
    *,
    frequency_hz: float = 2.0,
    duration_s: float = 10.0,
    base_amplitude_m: float = 1.5e-3,
    ratio: float = 1.8,
    phase_rad: float = -0.7,
    base: StreamSpec | None = None,
    sprung: StreamSpec | None = None,
    t0_s: float = 1000.0,
) -> Record:
    """A steady sinusoidal record: u = A cos(w t + p0), x = R A cos(w t + p0 + phase)."""
    base = base or StreamSpec()
    sprung = sprung or StreamSpec(rate_hz=500.0, clock_offset_s=0.7e-3, clock_drift_ppm=40.0)
    p0 = rng.uniform(-math.pi, math.pi)
    w = 2.0 * math.pi * frequency_hz
    tu, tx = sample_times(base, t0_s, duration_s), sample_times(sprung, t0_s, duration_s)
    arg_u, arg_x = w * (tu - t0_s) + p0, w * (tx - t0_s) + p0 + phase_rad
    u = measure(base, tu, base_amplitude_m * np.cos(arg_u), arg_u, base_amplitude_m, rng)
    x = measure(sprung, tx, ratio * base_amplitude_m * np.cos(arg_x), arg_x, ratio * base_amplitude_m, rng)
    return Record(tu, u, tx, x, frequency_hz, base_amplitude_m, ratio, phase_rad, base, sprung)


def sdof_step_record(
    rng: np.random.Generator,
    *,
    frequencies_hz: Sequence[float],
    dwell_s: Sequence[float],
    natural_frequency_hz: float = 2.478,
    damping_ratio: float = 0.05,
    base_amplitude_m: float = 1.5e-3,
    base: StreamSpec | None = None,
    sprung: StreamSpec | None = None,
    t0_s: float = 1000.0,
) -> tuple[Record, list[complex]]:
    """Base excitation stepped through ``frequencies_hz`` (phase-continuous) driving a real SDOF system.

    x1 is integrated (scipy lsim on a 10 kHz grid, then evaluated at the sprung sample instants), so every
    step has its true transient. Returns the record and the steady truth H(j w) for each frequency.
    """
    from scipy import signal

    base = base or StreamSpec()
    sprung = sprung or StreamSpec(rate_hz=500.0, clock_offset_s=0.7e-3, clock_drift_ppm=40.0)
    duration = float(sum(dwell_s))
    wn, z = 2.0 * math.pi * natural_frequency_hz, damping_ratio
    grid = np.arange(0.0, duration + 1e-3, 1e-4)
    edges = np.cumsum([0.0, *dwell_s])
    f_grid = np.asarray(frequencies_hz, dtype=float)[np.searchsorted(edges[1:-1], grid, side="right")]
    theta = np.concatenate([[0.0], np.cumsum(2.0 * math.pi * f_grid[:-1] * np.diff(grid))])
    u_grid = base_amplitude_m * np.sin(theta)
    system = signal.lti([2.0 * z * wn, wn**2], [1.0, 2.0 * z * wn, wn**2])
    _, x_grid, _ = signal.lsim(system, u_grid, grid)
    tu, tx = sample_times(base, t0_s, duration), sample_times(sprung, t0_s, duration)
    th_u, th_x = np.interp(tu - t0_s, grid, theta), np.interp(tx - t0_s, grid, theta)
    u = measure(base, tu, base_amplitude_m * np.sin(th_u), th_u, base_amplitude_m, rng)
    x = measure(sprung, tx, _cubic(grid, x_grid, tx - t0_s), th_x, base_amplitude_m, rng)
    truth = []
    for f in frequencies_hz:
        s = 2j * math.pi * f
        truth.append(complex((2.0 * z * wn * s + wn**2) / (s * s + 2.0 * z * wn * s + wn**2)))
    f_last = float(frequencies_hz[-1])
    h = truth[-1]
    return Record(tu, u, tx, x, f_last, base_amplitude_m, abs(h), float(np.angle(h)), base, sprung), truth


def _cubic(grid: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    from scipy.interpolate import CubicSpline

    return np.asarray(CubicSpline(grid, values)(t))
