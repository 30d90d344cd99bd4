"""Streaming transmissibility estimator: frequency step -> settle -> measure to a target uncertainty -> point.

Feed samples of the base u, sprung mass x (each on its own sample times, seconds of any monotonic time base),
optionally the cam speed and the operating point, and call :meth:`TransmissibilityPipeline.poll`. The live
node and offline bag replay both drive this one class, so the same samples give the same numbers.

States: ``idle`` (no excitation, or the point at this frequency is done), ``settling`` (a new frequency:
waiting for the steady-state test), ``measuring`` (accumulating one window until mt1_std / mt1 reaches
``target_rel_std`` or ``max_dwell_s`` passes; a frequency step before that emits it unconverged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from airdamper_rig.estimation.curve import TransmissibilityPoint
from airdamper_rig.estimation.sinefit import (
    SineFit,
    coarse_frequency_hz,
    fit_sine,
    n_parameters,
    refine_frequency,
    transfer,
)
from airdamper_rig.estimation.steady_state import cycle_estimates, steady_state_test
from airdamper_rig.parameters import ParameterSpec, ParameterTable

CLOCK_RESTART_S = 1.0
"""A stream going back in time by more than this [s] is a restarted clock: everything is reset."""


@dataclass
class EstimatorConfig:
    """Estimator settings (SI). Only the natural frequency has no default."""

    natural_frequency_hz: float
    target_rel_std: float = 2e-3  # a point is done when mt1_std / mt1 reaches this [-]
    max_dwell_s: float = 60.0  # ... or when its window is this long [s]
    min_cycles: float = 10.0  # shortest measured window [cycles]
    harmonics: int = 5  # highest harmonic fitted (2..harmonics are nuisance columns)
    steady_cycles: float = 8.0  # steady-state test window [cycles]
    steady_tolerance: float = 1e-3  # per-cycle relative change regarded as steady [-]
    max_settle_s: float = 60.0  # measure anyway (steady = 0) after settling this long [s]
    frequency_step_rel: float = 0.01  # relative change of the excitation frequency that starts a new point
    min_frequency_hz: float = 0.2  # below this the excitation is off [Hz]
    max_frequency_hz: float = 20.0  # search limit when the frequency comes from u alone [Hz]
    min_base_amplitude_m: float = 5e-5  # below this base amplitude the excitation is off [m]
    update_period_s: float = 0.5  # data time between evaluations [s]
    cam_window_s: float = 1.0  # cam speed median window [s]
    cam_timeout_s: float = 3.0  # cam data older than this: frequency from u alone [s]

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first bad setting."""
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"{f.name} must be a finite number, got {value!r}")
            if value <= 0:
                raise ValueError(f"{f.name} must be > 0, got {value!r}")
        if int(self.harmonics) != self.harmonics:
            raise ValueError(f"harmonics must be an integer, got {self.harmonics!r}")
        if self.min_frequency_hz >= self.max_frequency_hz:
            raise ValueError(
                f"min_frequency_hz ({self.min_frequency_hz}) must be below max_frequency_hz "
                f"({self.max_frequency_hz})"
            )
        if self.steady_cycles < 4:
            raise ValueError(
                f"steady_cycles must be >= 4 (the test needs 4 blocks), got {self.steady_cycles}"
            )


ESTIMATOR_PARAMETERS = ParameterTable(
    ParameterSpec(name, description, minimum, maximum)
    for name, description, minimum, maximum in (
        ("target_rel_std", "a point is done when mt1_std / mt1 reaches this [-]", 1e-5, 0.5),
        ("max_dwell_s", "longest measuring window per point [s]", 0.5, 3600.0),
        ("min_cycles", "shortest measuring window [cycles]", 2.0, 10000.0),
        ("harmonics", "highest harmonic in the sine fit (2..H are nuisance columns)", 1, 10),
        ("steady_cycles", "steady-state test window [cycles]", 4.0, 1000.0),
        ("steady_tolerance", "per-cycle relative change regarded as steady [-]", 1e-6, 0.1),
        ("max_settle_s", "measure anyway (steady = 0) after settling this long [s]", 0.5, 3600.0),
        ("frequency_step_rel", "relative frequency change that starts a new point [-]", 1e-4, 0.5),
        ("min_frequency_hz", "excitation below this is off [Hz]", 0.01, 100.0),
        ("max_frequency_hz", "frequency search limit without the cam [Hz]", 0.1, 500.0),
        ("min_base_amplitude_m", "base amplitude below this is no excitation [m]", 1e-9, 0.1),
        ("update_period_s", "data time between evaluations [s]", 0.01, 60.0),
        ("cam_window_s", "cam speed median window [s]", 0.01, 60.0),
        ("cam_timeout_s", "cam data older than this: frequency from the base signal [s]", 0.1, 600.0),
    )
)
"""The estimator node's dynamic parameters: every EstimatorConfig field but the natural frequency."""


class _Stream:
    """Time-ordered samples of one signal in a growable numpy buffer; windows are views, never copies.

    Appends go after the live region ``[lo, hi)``; :meth:`discard_before` only moves ``lo``. When the
    buffer is full the live samples move to a new buffer of twice their size (amortised O(1) per sample,
    memory bounded by what the pipeline keeps). Live data is never overwritten in place, so a window
    taken before an append stays valid.
    """

    MIN_CAPACITY = 4096
    _t: np.ndarray
    _v: np.ndarray
    _lo: int
    _hi: int

    def __init__(self) -> None:
        self.dropped = 0
        self.clear()

    def __len__(self) -> int:
        return self._hi - self._lo

    @property
    def first_t(self) -> float:
        return float(self._t[self._lo]) if self._hi > self._lo else math.nan

    @property
    def last_t(self) -> float:
        return float(self._t[self._hi - 1]) if self._hi > self._lo else math.nan

    def append(self, t: np.ndarray, v: np.ndarray) -> None:
        """Append samples; out-of-order and duplicate ones (not after all earlier times) are dropped."""
        last = self._t[self._hi - 1] if self._hi > self._lo else -math.inf
        if t[0] > last and (t.size == 1 or (t[1:] > t[:-1]).all()):
            keep = None  # the usual case: all in order
        elif t.size == 1:
            keep = t > last
        else:
            previous = np.empty_like(t)
            previous[0] = last
            np.maximum(np.maximum.accumulate(t[:-1]), last, out=previous[1:])
            keep = t > previous
        n_keep = t.size if keep is None else int(np.count_nonzero(keep))
        if n_keep < t.size:
            self.dropped += t.size - n_keep
            t, v = t[keep], v[keep]
        if self._hi + n_keep > self._t.size:
            self._regrow(n_keep)
        self._t[self._hi : self._hi + n_keep] = t
        self._v[self._hi : self._hi + n_keep] = v
        self._hi += n_keep

    def _regrow(self, extra: int) -> None:
        n = len(self)
        capacity = max(self.MIN_CAPACITY, 2 * (n + extra))
        t, v = np.empty(capacity), np.empty(capacity)
        t[:n], v[:n] = self._t[self._lo : self._hi], self._v[self._lo : self._hi]
        self._t, self._v, self._lo, self._hi = t, v, 0, n

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """All kept samples (views)."""
        return self._t[self._lo : self._hi], self._v[self._lo : self._hi]

    def window(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Samples with t0 <= t <= t1 (views)."""
        t, v = self.arrays()
        lo, hi = np.searchsorted(t, t0), np.searchsorted(t, t1, side="right")
        return t[lo:hi], v[lo:hi]

    def last_before(self, t1: float) -> tuple[float, float] | None:
        """(time, value) of the last sample with t <= t1, or None."""
        t, v = self.arrays()
        i = int(np.searchsorted(t, t1, side="right")) - 1
        return (float(t[i]), float(v[i])) if i >= 0 else None

    def discard_before(self, t0: float) -> None:
        t, _ = self.arrays()
        self._lo += int(np.searchsorted(t, t0))

    def clear(self) -> None:
        self._t, self._v = np.empty(0), np.empty(0)
        self._lo = self._hi = 0


def _median(x: np.ndarray) -> float:
    """np.median of a 1-D finite array (same result), without its overhead on short arrays."""
    s = np.sort(x)
    n = s.size
    return float(s[n // 2]) if n % 2 else float((s[n // 2 - 1] + s[n // 2]) / 2)


def _stream_arrays(name: str, t_s: ArrayLike, values: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """1-D float arrays of the samples whose time and value are both finite."""
    t = np.asarray(t_s, dtype=float).ravel()
    v = np.asarray(values, dtype=float).ravel()
    if t.shape != v.shape:
        raise ValueError(f"{name}: times and values differ in length ({t.size} vs {v.size})")
    ok = np.isfinite(t)
    ok &= np.isfinite(v)
    return (t, v) if ok.all() else (t[ok], v[ok])


class TransmissibilityPipeline:
    """Turns base/sprung displacement streams into transmissibility points (contract C2)."""

    def __init__(self, config: EstimatorConfig) -> None:
        config.validate()
        self.config = config
        self._base, self._sprung, self._cam = _Stream(), _Stream(), _Stream()
        self._ops: list[tuple[float, float, float, float]] = []  # (t, pressure, zeta_a, k), NaN = absent
        self._pending: list[TransmissibilityPoint] = []
        self.status: dict[str, Any] = {}
        self.points_discarded = 0  # measuring points lost to a frequency step before min_cycles
        self.status["points_discarded"] = 0
        self._reset_point(math.nan, math.nan)
        self._next_eval = -math.inf

    # ----- input -----
    def add_base(self, t_s: ArrayLike, u_m: ArrayLike) -> None:
        """Base displacement u [m] at sample times t_s [s]."""
        self._add(self._base, "base", t_s, u_m)

    def add_sprung(self, t_s: ArrayLike, x_m: ArrayLike) -> None:
        """Sprung-mass displacement x1 [m] at sample times t_s [s]."""
        self._add(self._sprung, "sprung", t_s, x_m)

    def add_cam(self, t_s: ArrayLike, speed_rad_s: ArrayLike) -> None:
        """Cam speed [rad/s]; excitation frequency = |speed| / 2 pi."""
        self._add(self._cam, "cam", t_s, speed_rad_s)

    def add_operating_point(
        self,
        t_s: float | None,
        pressure_pa: float | None = None,
        zeta_a: float | None = None,
        k: float | None = None,
    ) -> None:
        """Operating point sample; ``t_s`` None stamps it with the latest base sample time."""
        if t_s is None:
            t_s = self._base.last_t if len(self._base) else -math.inf
        values = [math.nan if v is None else float(v) for v in (pressure_pa, zeta_a, k)]
        values = [v if math.isfinite(v) else math.nan for v in values]
        if math.isfinite(float(t_s)) or t_s == -math.inf:
            self._ops.append((float(t_s), values[0], values[1], values[2]))

    def _add(self, stream: _Stream, name: str, t_s: ArrayLike, values: ArrayLike) -> None:
        t, v = _stream_arrays(name, t_s, values)
        if t.size == 0:
            return
        if len(stream) and t[0] < stream.last_t - CLOCK_RESTART_S:
            self.reset()
        stream.append(t, v)

    def reset(self) -> None:
        """Forget all samples and the current point (e.g. a clock restart)."""
        for s in (self._base, self._sprung, self._cam):
            s.clear()
        self._ops.clear()
        self._reset_point(math.nan, math.nan)
        self._next_eval = -math.inf

    # ----- output -----
    def poll(self) -> list[TransmissibilityPoint]:
        """Points completed since the last poll.

        Evaluations run at data times on a fixed grid (multiples of ``update_period_s``), each on the samples
        up to its grid time, so the result does not depend on how the samples were chunked or when poll was
        called: live and offline replay give the same numbers.
        """
        now = self._data_time()
        period = self.config.update_period_s
        while math.isfinite(now):
            t_eval = max(self._next_eval, math.ceil(self._first_t / period) * period)
            t_eval = self._skip_pause(t_eval, period)
            if t_eval > now:
                break
            self._next_eval = t_eval + period
            self._evaluate(t_eval)
            self._next_eval = period * math.ceil(self._next_eval / period - 1e-9)
        return self.poll_pending()

    def _skip_pause(self, t_eval: float, period: float) -> float:
        """After a pause in the base stream, jump to the grid time of its next sample (data-determined)."""
        t, _ = self._base.arrays()
        i = int(np.searchsorted(t, t_eval - period))
        if i < t.size and t[i] > t_eval + period:
            return float(math.ceil(t[i] / period) * period)
        return t_eval

    def finish(self) -> list[TransmissibilityPoint]:
        """End of data: run the remaining evaluations, then close a measuring window with enough cycles."""
        self.poll()
        now = self._data_time(final=True)
        if math.isfinite(now) and self.state == "measuring" and now - self._t_start >= self._min_window_s():
            try:
                self._emit(self._measure(self._t_start, now))
            except (ValueError, np.linalg.LinAlgError) as exc:  # e.g. one stream has no samples left
                self.status.update(reason=f"finish: {exc}")
        return self.poll_pending()

    def poll_pending(self) -> list[TransmissibilityPoint]:
        out, self._pending = self._pending, []
        return out

    # ----- state machine -----
    def _reset_point(self, frequency_hz: float, t_reset: float) -> None:
        self.state = "idle" if not math.isfinite(frequency_hz) else "settling"
        self._f_point = frequency_hz
        self._t_reset = t_reset
        self._t_start = math.nan
        self._t_confirmed = math.nan  # the frequency was last confirmed on data from this time on [s]
        self._measure_at = -math.inf  # measurements are skipped before this grid time [s]
        self._steady = True
        self._done = False

    @property
    def _first_t(self) -> float:
        return max(self._base.first_t, self._sprung.first_t)

    def _data_time(self, final: bool = False) -> float:
        """Time up to which every live stream has samples (the cam counts while it is fresh)."""
        if not len(self._base) or not len(self._sprung):
            return math.nan
        now = min(self._base.last_t, self._sprung.last_t)
        if not final and len(self._cam) and self._cam.last_t >= now - self.config.cam_timeout_s:
            now = min(now, self._cam.last_t)
        return now

    def _min_window_s(self) -> float:
        return self.config.min_cycles / self._f_point

    def _steady_window_s(self, f: float) -> float:
        return self.config.steady_cycles / f

    def _evaluate(self, now: float) -> None:
        found = self._excitation_frequency(now)
        if found is None:
            self._close_interrupted(now, "excitation off")
            self._reset_point(math.nan, math.nan)
            self._trim(now - 5.0)
            return
        f_now, t_seen = found
        if not math.isfinite(self._f_point) or abs(f_now - self._f_point) > (
            self.config.frequency_step_rel * self._f_point
        ):
            self.status.update(reason=f"frequency step to {f_now:.4g} Hz")
            self._close_interrupted(now, f"frequency step to {f_now:.4g} Hz")
            self._reset_point(f_now, now)
        else:
            self._t_confirmed = t_seen
        if self._done:
            self.state = "idle"
            self._trim(now - 2.0 * self._steady_window_s(self._f_point))
            return
        if self.state == "settling":
            self._settle(now)
        if self.state == "measuring" and now >= self._measure_at:
            self._check_measurement(now)
        self.status.update(state=self.state, frequency_hz=self._f_point)

    def _excitation_frequency(self, now: float) -> tuple[float, float] | None:
        """(frequency [Hz], start of the data it was found from [s]) at ``now``; None = excitation off."""
        cfg = self.config
        last_cam = self._cam.last_before(now)
        if last_cam is not None and last_cam[0] >= now - cfg.cam_timeout_s:
            t_seen = now - cfg.cam_window_s
            _, speed = self._cam.window(t_seen, now)
            if speed.size:
                f = abs(_median(speed)) / (2.0 * math.pi)
            else:  # a slow cam stream: its last sample before now
                t_seen, f = last_cam[0], abs(last_cam[1]) / (2.0 * math.pi)
            self.status.update(frequency_source="cam")
            return (f, t_seen) if f >= cfg.min_frequency_hz else None
        self.status.update(frequency_source="base")
        span = max(3.0, self._steady_window_s(self._f_point) if math.isfinite(self._f_point) else 0.0)
        t, u = self._base.window(now - span, now)
        if t.size < 4 * n_parameters(cfg.harmonics) or t[-1] - t[0] < 0.5 * span:
            return None
        try:
            fit = None
            if math.isfinite(self._f_point):  # cheap path: the frequency has not moved far
                fit = self._frequency_fit(t, u, self._f_point)
            if fit is None or fit.residual_rms_m > 0.2 * fit.amplitude_m:
                fit = self._frequency_fit(
                    t, u, coarse_frequency_hz(t, u, cfg.min_frequency_hz, cfg.max_frequency_hz)
                )
        except (ValueError, np.linalg.LinAlgError):
            return None
        f = fit.frequency_hz
        if (
            fit.amplitude_m < cfg.min_base_amplitude_m
            or not cfg.min_frequency_hz <= f <= cfg.max_frequency_hz
        ):
            return None
        return f, float(t[0])

    def _frequency_fit(self, t: np.ndarray, u: np.ndarray, f0: float) -> SineFit:
        f, _ = refine_frequency(t, u, f0, self.config.harmonics)
        return fit_sine(t, u, f, harmonics=self.config.harmonics)

    def _settle(self, now: float) -> None:
        cfg = self.config
        span = self._steady_window_s(self._f_point)
        t0 = now - span
        self._trim(t0 - 1.0)
        if t0 < self._t_reset:
            self.status.update(reason="settling: collecting cycles after the frequency step")
            return
        tu, u = self._base.window(t0, now)
        tx, x = self._sprung.window(t0, now)
        try:
            f, _ = refine_frequency(tu, u, self._f_point, cfg.harmonics)
            est = cycle_estimates(tu, u, tx, x, f, t0, now, cfg.harmonics)
        except (ValueError, np.linalg.LinAlgError) as exc:
            self.status.update(reason=f"settling: {exc}")
            return
        if est.base_amplitude_m.size and float(np.median(est.base_amplitude_m)) < cfg.min_base_amplitude_m:
            self.status.update(reason="settling: base amplitude below min_base_amplitude_m")
            return
        result = steady_state_test(est, cfg.steady_tolerance)
        self.status.update(steady_trend_z=result.trend_z, steady_chi2=result.chi2_per_dof)
        if result.steady or now - self._t_reset > cfg.max_settle_s:
            self.state, self._t_start, self._steady = "measuring", now, result.steady
            self.status.update(reason="measuring" if result.steady else f"settle timeout: {result.reason}")
        else:
            self.status.update(reason=f"settling: {result.reason}")

    def _check_measurement(self, now: float) -> None:
        cfg = self.config
        elapsed = now - self._t_start
        if elapsed < min(self._min_window_s(), cfg.max_dwell_s):
            return
        try:
            point = self._measure(self._t_start, now)
        except (ValueError, np.linalg.LinAlgError) as exc:
            self.status.update(reason=f"measuring: {exc}")
            return
        rel = point.mt1_std / point.mt1
        self.status.update(mt1_rel_std=rel)
        if point.converged or elapsed >= cfg.max_dwell_s:
            self._emit(point)
            return
        # rel std falls as 1/sqrt(T): skip measurements (not the frequency checks) until the target is
        # about to be reached; the next measurement is at the first grid time at or after that
        needed = elapsed * (rel / cfg.target_rel_std) ** 2
        target = min(self._t_start + 0.9 * needed, self._t_start + cfg.max_dwell_s)
        period = cfg.update_period_s
        self._measure_at = period * math.ceil(target / period - 1e-9)

    def _close_interrupted(self, now: float, reason: str) -> None:
        """The excitation changed while measuring: emit the point as measured so far (converged = 0 unless
        it just got there) on a window that ends where the data of the last check that still found the
        point's frequency begins; discard it and count it when that window is shorter than ``min_cycles``."""
        if self.state != "measuring" or self._done:
            return
        t0, t1 = self._t_start, self._t_confirmed
        window = t1 - t0 if math.isfinite(t1) else 0.0
        why = f"{reason} after {now - t0:.3g} s of measuring"
        if window < self._min_window_s():
            self._discard(f"{why}: {max(window, 0.0):.3g} s of usable window < min_cycles")
            return
        try:
            point = self._measure(t0, t1)
        except (ValueError, np.linalg.LinAlgError) as exc:
            self._discard(f"{why}: {exc}")
            return
        self._emit(point)
        state = "converged" if point.converged else "unconverged"
        self.status.update(reason=f"{why}: point at {point.frequency_hz:.4g} Hz emitted {state}")

    def _discard(self, reason: str) -> None:
        self.points_discarded += 1
        self.status.update(points_discarded=self.points_discarded, reason=f"point discarded: {reason}")

    def _emit(self, point: TransmissibilityPoint) -> None:
        self._pending.append(point)
        self._done = True
        self.state = "idle"
        self.status.update(state="idle", reason=f"point at {point.frequency_hz:.4g} Hz done")

    # ----- measurement -----
    def _measure(self, t0: float, t1: float) -> TransmissibilityPoint:
        cfg = self.config
        tu, u = self._base.window(t0, t1)
        tx, x = self._sprung.window(t0, t1)
        f, f_std = refine_frequency(tu, u, self._f_point, cfg.harmonics)
        t_ref = 0.5 * (t0 + t1)
        fu = fit_sine(tu, u, f, t_ref, cfg.harmonics)
        fx = fit_sine(tx, x, f, t_ref, cfg.harmonics)
        tr = transfer(fu, fx)
        low, high = tr.ratio_ci95
        pressure, zeta_a, k = self._operating_point(t0, t1)
        self.status.update(snr_base_db=fu.snr_db, snr_sprung_db=fx.snr_db, thd_base=fu.thd, thd_sprung=fx.thd)
        return TransmissibilityPoint(
            frequency_hz=f,
            lambda_=f / cfg.natural_frequency_hz,
            mt1=tr.ratio,
            phase_deg=math.degrees(tr.phase_rad),
            mt1_std=tr.ratio_std,
            phase_std_deg=math.degrees(tr.phase_std_rad),
            mt1_ci95_low=low,
            mt1_ci95_high=high,
            thd_base=fu.thd,
            thd_sprung=fx.thd,
            snr_base_db=fu.snr_db,
            snr_sprung_db=fx.snr_db,
            n_base=float(fu.n_samples),
            n_sprung=float(fx.n_samples),
            t_start_s=t0,
            t_end_s=t1,
            k=k,
            zeta_a=zeta_a,
            pressure_pa=pressure,
            frequency_std_hz=f_std,
            steady=float(self._steady),
            converged=float(tr.ratio_std / tr.ratio <= cfg.target_rel_std),
        )

    def _operating_point(self, t0: float, t1: float) -> tuple[float, float, float]:
        """Mean of each quantity over [t0, t1]; else its last value before t1; else NaN."""
        if not self._ops:
            return math.nan, math.nan, math.nan
        ops = np.array(self._ops, dtype=float)
        out = []
        for col in (1, 2, 3):
            finite = np.isfinite(ops[:, col])
            inside = finite & (ops[:, 0] >= t0) & (ops[:, 0] <= t1)
            before = finite & (ops[:, 0] <= t1)
            if inside.any():
                out.append(float(np.mean(ops[inside, col])))
            elif before.any():
                out.append(float(ops[np.flatnonzero(before)[-1], col]))
            else:
                out.append(math.nan)
        return out[0], out[1], out[2]

    def _trim(self, t_keep: float) -> None:
        """Drop samples before t_keep; operating points before it collapse into one carried record."""
        if not math.isfinite(t_keep):
            return
        for s in (self._base, self._sprung, self._cam):
            s.discard_before(t_keep)
        old = [op for op in self._ops if op[0] < t_keep]
        if len(old) > 1:
            carried = [t_keep]
            for col in (1, 2, 3):
                vals = [op[col] for op in old if math.isfinite(op[col])]
                carried.append(vals[-1] if vals else math.nan)
            kept = [op for op in self._ops if op[0] >= t_keep]
            self._ops = [(carried[0], carried[1], carried[2], carried[3]), *kept]
