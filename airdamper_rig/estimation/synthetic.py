"""Synthetic LVDT records with known truth, for the estimator's tests and benchmarks (pure numpy/scipy).

Two boards sample on their own clocks (different rates, offsets, optional dropped-sample gaps); each sample
gets noise (white, or out of a conditioner's first-order bandwidth as in model.sensors), a slow drift,
harmonics, and 12-bit quantisation (LSB 50 mm / 4096 = 12.2 um).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from airdamper_rig.model.sensors import band_limited_noise_next

LVDT_LSB_M = 50e-3 / 4096
"""12-bit ADC over +/-25 mm [m]."""
GRID_S = 2.5e-4
"""Integration grid of the stepped records [s] (lsim, input linear between grid points: 1e-5 at 6 Hz)."""


@dataclass(frozen=True)
class StreamSpec:
    """How one board samples and what it adds to the true signal."""

    rate_hz: float = 500.0
    clock_offset_s: float = 0.0  # first sample instant after the record start [s]
    clock_drift_ppm: float = 0.0  # board clock rate error (sample period scaled by 1 + ppm 1e-6)
    noise_m: float = 7e-6  # noise rms [m]
    bandwidth_hz: float = 0.0  # the conditioner's bandwidth the noise comes through [Hz]; 0 = white
    lsb_m: float = LVDT_LSB_M  # quantisation step [m]; 0 = none
    drift_m_per_s: float = 0.0  # slow linear drift of the reading [m/s]
    offset_m: float = 0.0
    harmonics: dict[int, float] = field(default_factory=dict)  # h -> amplitude relative to the fundamental
    gaps_s: tuple[tuple[float, float], ...] = ()  # (start, end) intervals with no samples

    @property
    def noise_var_m2(self) -> float:
        """Noise variance of one sample: noise^2 + LSB^2 / 12 [m^2]."""
        return self.noise_m**2 + self.lsb_m**2 / 12.0

    @property
    def sample_correlation(self) -> float:
        """Correlation of the conditioner's noise between neighbouring samples, exp(-2 pi bw / rate) [-]."""
        return math.exp(-2.0 * math.pi * self.bandwidth_hz / self.rate_hz) if self.bandwidth_hz > 0 else 0.0

    @property
    def long_run_var_m2(self) -> float:
        """The white-noise variance with the same effect on a slow sine fit (its low-frequency density
        times the rate): noise^2 (1 + a) / (1 - a) + LSB^2 / 12, a = :attr:`sample_correlation` [m^2]."""
        a = self.sample_correlation
        return self.noise_m**2 * (1.0 + a) / (1.0 - a) + self.lsb_m**2 / 12.0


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
        """Cramer-Rao bound of var(R)/R^2 (= var(phase) [rad^2]): 2 s_u^2/(N_u A_u^2) + 2 s_x^2/(N_x A_x^2),
        s^2 the long-run noise variance of each stream."""
        a_x = self.ratio * self.base_amplitude_m
        return 2.0 * self.base.long_run_var_m2 / (self.tu.size * self.base_amplitude_m**2) + (
            2.0 * self.sprung.long_run_var_m2 / (self.tx.size * a_x**2)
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
    y: np.ndarray = clean + spec.offset_m + spec.drift_m_per_s * (t - t[0] if t.size else t)
    for h, rel in spec.harmonics.items():
        y = y + rel * amp * np.cos(h * fundamental + 0.3 * h)
    y = y + _noise(spec, t, rng)
    if spec.lsb_m > 0:
        y = np.round(y / spec.lsb_m) * spec.lsb_m
    return y


def _noise(spec: StreamSpec, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The board's noise at sample times ``t`` [m]: white, or a stationary Ornstein-Uhlenbeck process with
    the correlation time 1 / (2 pi bandwidth) sampled exactly (gaps included)."""
    z: np.ndarray = rng.standard_normal(t.size)
    if spec.bandwidth_hz <= 0.0 or t.size == 0:
        return spec.noise_m * z
    correlation = np.exp(-2.0 * math.pi * spec.bandwidth_hz * np.diff(t)).tolist()
    draws = z.tolist()
    out = np.empty(t.size)
    out[0] = value = spec.noise_m * draws[0]
    for i, a in enumerate(correlation, start=1):
        value = band_limited_noise_next(value, a, spec.noise_m, draws[i])
        out[i] = value
    return out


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


@dataclass(frozen=True)
class Drive:
    """How the cam reaches each commanded frequency: a ramp limit, then the motor's first-order lag."""

    ramp_hz_per_s: float = math.inf  # inf: the command steps
    motor_time_constant_s: float = 0.0  # 0: the cam follows the command at once (phase-continuous steps)
    cam_rate_hz: float = 100.0  # encoder speed samples
    cam_lsb_rad_s: float = 1e-3  # speed quantisation (the board reports mrad/s)


@dataclass(frozen=True)
class SteppedRecord:
    """A stepped-sine record through a linear plant, with the cam speed the encoder reports."""

    record: Record
    truth: list[complex]  # steady H(j w) per commanded frequency
    cam_t: np.ndarray
    cam_speed_rad_s: np.ndarray
    edges_s: np.ndarray  # command times (record time base), len(frequencies) + 1


def frequency_trajectory(
    grid_s: np.ndarray, commands_hz: np.ndarray, drive: Drive, start_hz: float
) -> np.ndarray:
    """Cam frequency on the uniform ``grid_s`` [s] for the commanded frequency per grid point: the command
    ramp-limited, then the motor's first-order lag (exact on the grid)."""
    ramped = np.asarray(commands_hz, dtype=float).copy()
    if math.isfinite(drive.ramp_hz_per_s):
        changes = np.flatnonzero(np.diff(commands_hz)) + 1
        level = start_hz
        for i, j in zip([0, *changes.tolist()], [*changes.tolist(), grid_s.size], strict=True):
            target = float(commands_hz[i])
            t = grid_s[i:j] - grid_s[i]
            ramped[i:j] = level + np.clip(target - level, -drive.ramp_hz_per_s * t, drive.ramp_hz_per_s * t)
            level = float(ramped[j - 1])
    if drive.motor_time_constant_s <= 0:
        return ramped
    from scipy.signal import lfilter

    a = math.exp(-float(grid_s[1] - grid_s[0]) / drive.motor_time_constant_s)
    out, _ = lfilter([1.0 - a], [1.0, -a], ramped, zi=[a * start_hz])
    return np.asarray(out, dtype=float)


def stepped_record(
    rng: np.random.Generator,
    *,
    frequencies_hz: Sequence[float],
    dwell_s: Sequence[float],
    transfer: tuple[Sequence[float], Sequence[float]],
    natural_frequency_hz: float = 2.478,
    drive: Drive | None = None,
    base_amplitude_m: float = 1.5e-3,
    base: StreamSpec | None = None,
    sprung: StreamSpec | None = None,
    t0_s: float = 1000.0,
    start_hz: float | None = None,
) -> SteppedRecord:
    """Base excitation stepped through ``frequencies_hz`` (each held ``dwell_s``) driving the linear plant
    X1/U = N(s/w1) / D(s/w1) (``transfer`` = (N, D) coefficients, highest power first; e.g.
    model.poles.frf_polynomials). The cam follows the commands through ``drive``; x1 is integrated
    (scipy lsim on a 4 kHz grid, then evaluated at the sprung sample instants), so every step has its
    true transient. ``start_hz`` (default the first frequency) is where the cam runs in steady state
    before the record starts."""
    from scipy import signal

    base = base or StreamSpec()
    sprung = sprung or StreamSpec(rate_hz=500.0, clock_offset_s=0.7e-3, clock_drift_ppm=40.0)
    drive = drive or Drive()
    w1 = 2.0 * math.pi * natural_frequency_hz
    num, den = (np.asarray(c, dtype=float) for c in transfer)
    scale_num = num / w1 ** np.arange(num.size - 1, -1, -1)  # N(s / w1) in powers of s
    scale_den = den / w1 ** np.arange(den.size - 1, -1, -1)
    duration = float(sum(dwell_s))
    first = float(frequencies_hz[0]) if start_hz is None else float(start_hz)
    grid = np.arange(0.0, duration + 1e-3, GRID_S)
    edges = np.cumsum([0.0, *dwell_s])
    commands = np.asarray(frequencies_hz, dtype=float)[
        np.clip(np.searchsorted(edges[1:-1], grid, side="right"), 0, len(dwell_s) - 1)
    ]
    f_grid = frequency_trajectory(grid, commands, drive, first)
    theta0 = rng.uniform(-math.pi, math.pi)
    theta = theta0 + np.concatenate([[0.0], np.cumsum(math.pi * (f_grid[:-1] + f_grid[1:]) * np.diff(grid))])
    u_grid = base_amplitude_m * np.sin(theta)
    plant = signal.lti(scale_num, scale_den).to_ss()
    x0 = None  # from rest, or in the steady state at the start frequency
    if first > 0:
        a, b = np.asarray(plant.A), np.asarray(plant.B)[:, 0]
        phasor = np.linalg.solve(2j * math.pi * first * np.eye(a.shape[0]) - a, b)
        x0 = np.imag(phasor * base_amplitude_m * np.exp(1j * theta0))
    _, x_grid, _ = signal.lsim(plant, u_grid, grid, X0=x0)
    tu, tx = sample_times(base, t0_s, duration), sample_times(sprung, t0_s, duration)
    th_u, th_x = np.interp(tu - t0_s, grid, theta), np.interp(tx - t0_s, grid, theta)
    u = measure(base, tu, base_amplitude_m * np.sin(th_u), th_u, base_amplitude_m, rng)
    x = measure(sprung, tx, _cubic(grid, x_grid, tx - t0_s), th_x, base_amplitude_m, rng)
    truth = [complex(np.polyval(scale_num, 2j * math.pi * f) / np.polyval(scale_den, 2j * math.pi * f))
             for f in frequencies_hz]  # fmt: skip
    cam_t = t0_s + np.arange(0.0, duration, 1.0 / drive.cam_rate_hz)
    speed = 2.0 * math.pi * np.interp(cam_t - t0_s, grid, f_grid)
    if drive.cam_lsb_rad_s > 0:
        speed = np.round(speed / drive.cam_lsb_rad_s) * drive.cam_lsb_rad_s
    h = truth[-1]
    rec = Record(
        tu, u, tx, x, float(frequencies_hz[-1]), base_amplitude_m, abs(h), float(np.angle(h)), base, sprung
    )
    return SteppedRecord(rec, truth, cam_t, speed, t0_s + edges)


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
    """Base excitation stepped through ``frequencies_hz`` (phase-continuous) driving a real SDOF system
    X1/U = (2 z s + 1) / (s^2 + 2 z s + 1), s in units of w_n (:func:`stepped_record`). Returns the record
    and the steady truth H(j w) for each frequency."""
    z = damping_ratio
    rec = stepped_record(
        rng, frequencies_hz=frequencies_hz, dwell_s=dwell_s, transfer=([2 * z, 1.0], [1.0, 2 * z, 1.0]),
        natural_frequency_hz=natural_frequency_hz, base_amplitude_m=base_amplitude_m, base=base,
        sprung=sprung, t0_s=t0_s, start_hz=0.0,
    )  # fmt: skip
    return rec.record, rec.truth


def _cubic(grid: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    from scipy.interpolate import CubicSpline

    return np.asarray(CubicSpline(grid, values)(t))


def feed_stepped_record(
    pipeline: Any,
    stepped: SteppedRecord,
    chunk_s: float = 0.1,
    pressure_pa: float | None = None,
) -> tuple[list[Any], list[Any]]:
    """Feed a stepped record to a TransmissibilityPipeline in chunks of ``chunk_s`` of data time, as a
    live node sees it (cam speeds, and when given the operating pressure, sampled at 10 Hz with its own
    stamps); returns (points, dwell records), finish() included."""
    rec = stepped.record
    points: list[Any] = []
    dwells: list[Any] = []
    edges = np.arange(rec.tu[0], max(rec.tu[-1], rec.tx[-1]) + chunk_s, chunk_s)
    t_op = np.arange(rec.tu[0], edges[-1], 0.1)
    cut = {name: np.searchsorted(t, edges, side="right") for name, t in
           (("u", rec.tu), ("x", rec.tx), ("cam", stepped.cam_t), ("op", t_op))}  # fmt: skip
    for k in range(1, edges.size):
        a, b = cut["u"][k - 1], cut["u"][k]
        pipeline.add_base(rec.tu[a:b], rec.u[a:b])
        a, b = cut["x"][k - 1], cut["x"][k]
        pipeline.add_sprung(rec.tx[a:b], rec.x[a:b])
        a, b = cut["cam"][k - 1], cut["cam"][k]
        pipeline.add_cam(stepped.cam_t[a:b], stepped.cam_speed_rad_s[a:b])
        if pressure_pa is not None:
            for t in t_op[cut["op"][k - 1] : cut["op"][k]].tolist():
                pipeline.add_operating_point(t, pressure_pa=pressure_pa)
        points += pipeline.poll()
        dwells += pipeline.poll_dwells()
    points += pipeline.finish()
    dwells += pipeline.poll_dwells()
    return points, dwells
