"""Streaming transmissibility estimator: frequency step -> settle -> measure to a target uncertainty -> point.

Feed samples of the base u, sprung mass x (each on its own sample times, seconds of any monotonic time base),
optionally the cam speed and the operating point, and call :meth:`TransmissibilityPipeline.poll`. The live
node, offline bag replay and the sweep all drive this one class, so the same samples give the same numbers.

Every stretch of data at one excitation frequency is a *dwell*. A dwell starts when the cam frequency has
arrived (it crossed the midpoint of its step) and is stable; it ends at the next step, when the excitation
stops or at the end of the data, and then leaves a :class:`DwellRecord`: its point, or why there is none.
Within a dwell (states ``settling`` -> ``measuring`` -> ``idle``):
- the window may start once the leftover transient's bias is below ``settle_bias_rel``: predicted from the
  poles of the physical model at the measured operating point and the measured cam approach
  (:mod:`airdamper_rig.estimation.settle`); without a model, from the data alone;
- the steady-state test on the window itself is the data check (a rig unlike the model fails it, and the
  window start moves on by a cycle); the tested cycles are then measured, not discarded;
- the point is done when mt1_std / mt1 <= ``target_rel_std``, the fit's variance inflation is at most
  ``max_variance_inflation`` and the window holds ``min_cycles``, or when ``max_dwell_s`` passes; a dwell that
  ends first still gives its point (converged = 0) if it has that much steady data.
``transient_fit`` puts the plant's free response and the drive approach in the fit model, so the window may
start during the transient (the covariance carries the cost).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from airdamper_rig.estimation.cam_track import band, centred_means, mean_between, steady_until_s
from airdamper_rig.estimation.curve import TransmissibilityPoint
from airdamper_rig.estimation.dwell import DwellRecord
from airdamper_rig.estimation.settle import DriveFit, DwellTransient, PlantModel, fit_drive_tail
from airdamper_rig.estimation.sinefit import (
    Decay,
    Modulation,
    SineFit,
    Transfer,
    coarse_frequency_hz,
    decay_columns,
    fit_sine,
    n_parameters,
    refine_frequency,
    transfer,
)
from airdamper_rig.estimation.steady_state import SteadyState, cycle_estimates, steady_state_test
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.poles import FreeResponse, window_bias_factor
from airdamper_rig.parameters import ParameterSpec, ParameterTable

CLOCK_RESTART_S = 1.0
"""A stream going back in time by more than this [s] is a restarted clock: everything is reset."""
DRIFT_SINE_CORRELATION = 24.0 / (4.0 * math.pi**2)
"""corr^2 of the drift column with the fundamental over n whole cycles is this / n^2."""
RINGING_CHI2 = 20.0  # chi-square (2 dof) above which a fitted ringing mode is significant (p = 5e-5)
STEP_SEARCH_S = 10.0  # how far back the step's midpoint crossing is looked for in the cam samples [s]
TIME_TOLERANCE_S = 1e-9  # a window this much short of its length is long enough (float rounding) [s]
OPERATING_POINT_LAG_S = 1.0  # the model uses operating-point samples at least this old: all have arrived [s]
OPERATING_POINT_SPAN_S = 1.0  # ... and the median of those over this span (noise, ripple) [s]
APPROACH_HISTORY_S = 2.0  # the cam's approach is followed from this long before the step's midpoint [s]


@dataclass
class EstimatorConfig:
    """Estimator settings (SI). Only the natural frequency has no default; every other field is a dynamic
    ROS parameter of the estimator node (ESTIMATOR_PARAMETERS)."""

    natural_frequency_hz: float
    target_rel_std: float = 2e-3  # a point is done when mt1_std / mt1 reaches this [-]
    max_dwell_s: float = 60.0  # ... or when its window is this long [s]
    min_cycles: float = 2.0  # shortest measured window [cycles]
    max_variance_inflation: float = 1.1  # ... and the fit's var / white-noise bound must be at most this
    harmonics: int = 5  # highest harmonic fitted (2..harmonics are nuisance columns)
    steady_cycles: float = 8.0  # steady-state test window without a model [cycles]
    steady_tolerance: float = 2e-4  # per-cycle relative change regarded as steady [-]
    settle_bias_rel: float = 5e-5  # leftover-transient bias allowed at the window start (model) [-]
    transient_fit: bool = True  # model the drive approach (and, when faster, the ringing modes) in the fit
    max_settle_s: float = 60.0  # measure anyway (steady = 0) after settling this long [s]
    frequency_step_rel: float = 0.01  # relative change of the excitation frequency that starts a new dwell
    min_frequency_hz: float = 0.2  # below this the excitation is off [Hz]
    max_frequency_hz: float = 20.0  # search limit when the frequency comes from u alone [Hz]
    min_base_amplitude_m: float = 5e-5  # below this base amplitude the excitation is off [m]
    update_period_s: float = 0.25  # data time between evaluations [s]
    cam_window_s: float = 0.25  # cam speed median window [s]
    cam_timeout_s: float = 3.0  # cam data older than this: frequency from u alone [s]

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first bad setting."""
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in (bool, "bool"):
                if not isinstance(value, bool):
                    raise ValueError(f"{f.name} must be true or false, got {value!r}")
                continue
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
        if self.min_cycles < 1:
            raise ValueError(f"min_cycles must be >= 1 (one whole cycle), got {self.min_cycles}")
        if self.max_variance_inflation <= 1.0:
            raise ValueError(f"max_variance_inflation must be > 1, got {self.max_variance_inflation}")

    @property
    def min_window_cycles(self) -> float:
        """Shortest window [cycles]: ``min_cycles``, and long enough that the drift column costs the
        fundamental at most ``max_variance_inflation`` (1 / (1 - 0.608 / n^2) <= inflation)."""
        separation = math.sqrt(DRIFT_SINE_CORRELATION / (1.0 - 1.0 / self.max_variance_inflation))
        return max(self.min_cycles, separation)


ESTIMATOR_PARAMETERS = ParameterTable(
    ParameterSpec(name, description, minimum, maximum)
    for name, description, minimum, maximum in (
        ("target_rel_std", "a point is done when mt1_std / mt1 reaches this [-]", 1e-5, 0.5),
        ("max_dwell_s", "longest measuring window per point [s]", 0.5, 3600.0),
        ("min_cycles", "shortest measuring window [cycles]", 1.0, 10000.0),
        (
            "max_variance_inflation",
            "a point needs var(Mt1) at most this times the noise bound of its window [-]",
            1.001,
            100.0,
        ),
        ("harmonics", "highest harmonic in the sine fit (2..H are nuisance columns)", 1, 10),
        ("steady_cycles", "steady-state test window without a model [cycles]", 4.0, 1000.0),
        ("steady_tolerance", "per-cycle relative change regarded as steady [-]", 1e-6, 0.1),
        (
            "settle_bias_rel",
            "leftover-transient bias allowed at the window start, from the model's poles [-]",
            1e-7,
            0.1,
        ),
        (
            "transient_fit",
            "model the cam approach (and, when faster, the ringing modes) in the fit",
            None,
            None,
        ),
        ("max_settle_s", "measure anyway (steady = 0) after settling this long [s]", 0.5, 3600.0),
        ("frequency_step_rel", "relative frequency change that starts a new dwell [-]", 1e-4, 0.5),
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


@dataclass
class _Dwell:
    """The open dwell: what is known about its frequency, its transient and its window."""

    frequency_hz: float
    from_hz: float  # frequency before the step (0: from rest)
    t_start: float  # the frequency arrived (midpoint crossing of the step) [s]
    t_window: float  # candidate start of the measured window [s]
    t_checked: float = -math.inf  # no window starts before this: failed data checks moved it on [s]
    settle_predicted_s: float = math.nan  # model-predicted settle time after t_start [s]
    min_window_s: float = math.nan  # shortest window the plan allows [s]
    fit_modes: bool = False  # the transient-aware fit carries the plant's ringing modes
    transient: DwellTransient | None = None
    state: str = "settling"  # settling | measuring | done
    steady: bool = True
    t_confirmed: float = math.nan  # the frequency was last confirmed on data from this time on [s]
    measure_at: float = -math.inf  # measurements are skipped before this grid time [s]
    point: TransmissibilityPoint | None = None
    reason: str = ""
    rejected_checks: int = 0  # steady-state tests that moved the window start on
    unsettled: str = ""  # the cam's approach is not over: how far it still moves (settling only)
    last_rejection: str = ""  # why the last of them failed


@dataclass(frozen=True)
class _Measurement:
    point: TransmissibilityPoint
    variance_inflation: float  # var(Mt1) / white-noise bound of the window [-]


def latest_base_time(
    base_t_s: np.ndarray, base_arrival_ns: np.ndarray, arrival_ns: np.ndarray, before_s: float = -math.inf
) -> np.ndarray:
    """Sample time [s] of the latest base sample that had arrived at each of ``arrival_ns`` (arrival times on
    one clock [ns], base arrivals ascending; ``before_s`` where none had: -inf before the first base sample).

    How an operating-point sample without a stamp of its own (std_msgs/Float64) is stamped, by the live node
    and by bag replay alike (a receipt time equal to a base sample's counts that sample as arrived)."""
    arrival_ns = np.asarray(arrival_ns)
    if not len(base_t_s):
        return np.full(arrival_ns.shape, before_s)
    i = np.searchsorted(base_arrival_ns, arrival_ns, side="right") - 1
    return np.where(i >= 0, base_t_s[np.maximum(i, 0)], before_s)


class TransmissibilityPipeline:
    """Turns base/sprung displacement streams into transmissibility points and dwell records.

    ``geometry`` gives the physical model (zeta1, Nt, and k, zeta_a from the pressure when they are not
    received): with it the settle time is predicted from the poles at the measured operating point;
    without it, or before an operating point arrives, settling is judged from the data alone.
    """

    def __init__(self, config: EstimatorConfig, geometry: RigGeometry | None = None) -> None:
        config.validate()
        self.config = config
        self.geometry = geometry
        self._base, self._sprung, self._cam = _Stream(), _Stream(), _Stream()
        self._ops: list[tuple[float, float, float, float]] = []  # (t, pressure, zeta_a, k), NaN = absent
        self._pending: list[TransmissibilityPoint] = []
        self._pending_dwells: list[DwellRecord] = []
        self.status: dict[str, Any] = {"dwells": 0, "dwells_without_point": 0}
        self.dwells_without_point = 0
        self._dwell: _Dwell | None = None
        self._from_hz = 0.0  # frequency of the last dwell (0: from rest)
        self._candidate_hz = math.nan  # no cam: the frequency found at the last evaluation in a transition
        self.state = "idle"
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
            self._close_dwell(stream.last_t, f"{name} clock restarted (jumped back in time)", usable=False)
            self.reset()
        stream.append(t, v)

    def reset(self) -> None:
        """Forget all samples and the current dwell (e.g. a clock restart)."""
        for s in (self._base, self._sprung, self._cam):
            s.clear()
        self._ops.clear()
        self._dwell, self._from_hz, self.state = None, 0.0, "idle"
        self._next_eval = -math.inf

    # ----- output -----
    def poll(self) -> list[TransmissibilityPoint]:
        """Points completed since the last poll (dwell records: :meth:`poll_dwells`).

        Evaluations run at data times on a fixed grid (multiples of ``update_period_s``), and also the moment
        a dwell's window becomes long enough, each on the samples up to its time: the schedule depends on
        the data only, so the result does not depend on how the samples were chunked or when poll was
        called, and live and offline replay give the same numbers.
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
            grid_next = period * (math.floor(t_eval / period + 1e-9) + 1)
            self._next_eval = min(grid_next, self._window_due(t_eval))
        return self.poll_pending()

    def _window_due(self, after: float) -> float:
        """When the open dwell's window first reaches the length it needs (inf if not after ``after``)."""
        d = self._dwell
        if d is None or d.state == "done":
            return math.inf
        if d.state == "settling":
            model = math.isfinite(d.settle_predicted_s)
            span = self._dwell_window_s(d) if model else self.config.steady_cycles / d.frequency_hz
            due = d.t_window + span
        else:
            due = max(d.measure_at, d.t_window + self._dwell_window_s(d))
        return due if due > after + 1e-9 else math.inf

    def _skip_pause(self, t_eval: float, period: float) -> float:
        """After a pause in the base stream, jump to the grid time of its next sample (data-determined)."""
        t, _ = self._base.arrays()
        i = int(np.searchsorted(t, t_eval - period))
        if i < t.size and t[i] > t_eval + period:
            return float(math.ceil(t[i] / period) * period)
        return t_eval

    def finish(self) -> list[TransmissibilityPoint]:
        """End of data: run the remaining evaluations, then close the open dwell on all that is left."""
        self.poll()
        now = self._data_time(final=True)
        if math.isfinite(now):
            self._close_dwell(now, "end of data", changed=False)
        return self.poll_pending()

    def poll_pending(self) -> list[TransmissibilityPoint]:
        out, self._pending = self._pending, []
        return out

    def poll_dwells(self) -> list[DwellRecord]:
        """Dwells closed since the last call, in time order: each with its point or the reason for none."""
        out, self._pending_dwells = self._pending_dwells, []
        return out

    # ----- dwell bookkeeping -----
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

    def _min_window_s(self, frequency_hz: float) -> float:
        return self.config.min_window_cycles / frequency_hz

    def _dwell_window_s(self, d: _Dwell) -> float:
        """The dwell's shortest window: the policy's, or longer when the plan fits the ringing modes."""
        base = self._min_window_s(d.frequency_hz)
        return max(base, d.min_window_s) if math.isfinite(d.min_window_s) else base

    def _evaluate(self, now: float) -> None:
        found = self._excitation_frequency(now)
        if found is None:
            self._close_dwell(now, "excitation stopped")
            self._from_hz = 0.0
            self._set_state("idle", "no excitation")
            self._trim(now - 5.0)
            return
        f_now, t_seen = found
        d = self._dwell
        if d is not None and abs(f_now - d.frequency_hz) > self.config.frequency_step_rel * d.frequency_hz:
            self._from_hz = d.frequency_hz
            self._close_dwell(now, f"frequency stepped to {f_now:.4g} Hz")
            d = None
        if d is None:
            if not self._frequency_stable(now, f_now):
                self._set_state("settling", f"frequency moving ({f_now:.4g} Hz)")
                self._trim(now - STEP_SEARCH_S)
                return
            d = self._open_dwell(now, f_now)
        d.t_confirmed = t_seen
        if d.state == "done":
            self._set_state("idle", d.reason)
            self._trim(now - 2.0 * self.config.steady_cycles / d.frequency_hz)
            return
        if d.state == "settling":
            self._settle(d, now)
        if d.state == "measuring" and now >= d.measure_at:
            self._check_measurement(d, now)
        self.status.update(frequency_hz=d.frequency_hz)

    def _set_state(self, state: str, reason: str) -> None:
        self.state = state
        self.status.update(state=state, reason=reason)

    def _frequency_stable(self, now: float, f_now: float) -> bool:
        """The frequency stays within half a step of ``f_now``: where the cam's approach ends (one
        exponential's final speed, or the mean since its period means arrived; not yet arrived: not
        stable), or (no cam) the frequency of the last half of the base span."""
        tolerance = 0.5 * self.config.frequency_step_rel * f_now
        if not self._cam_fresh(now):  # the same frequency at the last evaluation and on the last half span
            previous, self._candidate_hz = self._candidate_hz, f_now
            if not abs(previous - f_now) <= tolerance:
                return False
            t, u = self._base.window(now - 0.5 * self._base_span_s(f_now), now)
            try:
                return abs(refine_frequency(t, u, f_now, self.config.harmonics)[0] - f_now) <= tolerance
            except (ValueError, np.linalg.LinAlgError):
                return False
        if self._cam.first_t > now - 2.0 / f_now:
            return False  # the cam stream began less than two periods ago: wait for it
        drive = self._approach(now, f_now)
        if drive.tail is None and not math.isfinite(drive.arrived_s):
            return False  # not one exponential, and not arrived yet
        return abs(drive.final_hz - f_now) <= tolerance

    def _approach(self, now: float, f_now: float) -> DriveFit:
        """The cam's approach since the step's midpoint crossing, fitted as one exponential (its final
        speed is the period mean since the arrival when it does not look like one): while the motor
        approaches, the speeds of one cam window can all lie within half a step of their median with more
        than a step still to go."""
        t, f = self._cam_hz(now - STEP_SEARCH_S, now)
        floor = self.config.steady_tolerance * f_now
        return fit_drive_tail(t, f, self._midpoint_crossing_s(t, f, f_now, now), floor, f_now)

    def _arrival_s(self, now: float, f_now: float) -> float:
        """Where the cam crossed the midpoint of its step to ``f_now`` (``now`` without a cam)."""
        if not self._cam_fresh(now):
            return now
        t, f = self._cam_hz(now - STEP_SEARCH_S, now)
        return self._midpoint_crossing_s(t, f, f_now, now)

    def _midpoint_crossing_s(self, t: np.ndarray, f: np.ndarray, f_now: float, now: float) -> float:
        """The first cam sample (t [s], f [Hz]) after the last one that, and whose period mean (centred on it:
        noise and ripple cancel), is farther from ``f_now`` than half the step from the previous frequency;
        the first sample when none is, ``now`` when there are none."""
        half = 0.5 * abs(f_now - self._from_hz) if self._from_hz > 0 else 0.5 * f_now
        smooth = centred_means(t, f, 1.0 / f_now)
        away = np.flatnonzero((np.abs(f - f_now) > half) & (np.abs(smooth - f_now) > half))
        if away.size and away[-1] + 1 < t.size:
            return float(t[away[-1] + 1])
        return float(t[0]) if t.size else now

    def _cam_fresh(self, now: float) -> bool:
        last = self._cam.last_before(now)
        return last is not None and last[0] >= now - self.config.cam_timeout_s

    def _cam_hz(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        t, speed = self._cam.window(t0, t1)
        return t, np.abs(speed) / (2.0 * math.pi)

    def _open_dwell(self, now: float, f_now: float) -> _Dwell:
        """A new dwell at ``f_now``: it started where the cam crossed the step's midpoint (without a cam, at
        ``now``); the settle time follows from the model at the operating point, when there is one."""
        t_start = self._arrival_s(now, f_now)
        d = _Dwell(frequency_hz=f_now, from_hz=self._from_hz, t_start=t_start, t_window=t_start)
        self._dwell = d
        self._predict_settle(d, now)
        self.status.update(reason=f"dwell at {f_now:.4g} Hz", settle_predicted_s=d.settle_predicted_s)
        self.state = "settling"
        return d

    def _plant_model(self, t: float) -> PlantModel | None:
        """The physical model at the operating point before ``t`` (None: no geometry or no data): case 1
        while the controller reports k = zeta_a = 0 (damper detached), else the median pressure (stamped
        samples; else k and zeta_a) over OPERATING_POINT_SPAN_S ending
        OPERATING_POINT_LAG_S before ``t``, so that live and replay use the same samples whatever their
        arrival order (the latest sample before that when the span holds none)."""
        if self.geometry is None or not self._ops:
            return None
        ops = np.array(self._ops, dtype=float)
        t1 = t - OPERATING_POINT_LAG_S
        ops = ops[ops[:, 0] <= t1]
        recent = ops[:, 0] >= t1 - OPERATING_POINT_SPAN_S
        latest = {}
        for col, name in ((1, "pressure"), (2, "zeta_a"), (3, "k")):  # k = zeta_a = 0: no damper (case 1)
            good = np.isfinite(ops[:, col]) & ((ops[:, col] > 0) | (col > 1) & (ops[:, col] == 0))
            if np.any(good & recent):
                latest[name] = float(np.median(ops[good & recent, col]))
            else:
                latest[name] = float(ops[good, col][-1]) if np.any(good) else math.nan
        f1 = self.config.natural_frequency_hz
        if latest["k"] == 0.0 and latest["zeta_a"] == 0.0:  # detached: the tank's pressure acts on nothing
            return PlantModel.at(self.geometry, f1, 0.0, 0.0)
        if math.isfinite(latest["pressure"]):
            return PlantModel.at_pressure(self.geometry, f1, latest["pressure"])
        if math.isfinite(latest["k"]) and math.isfinite(latest["zeta_a"]):
            return PlantModel.at(self.geometry, f1, latest["k"], latest["zeta_a"])
        return None

    def _predict_settle(self, d: _Dwell, now: float) -> None:
        """(Re)compute the dwell's transient and the window start it allows, on the newest cam samples while
        settling. A drive tail that one exponential describes is modelled, with the plant's step at the
        midpoint crossing; any other approach (a ramp, an overshooting speed loop, one that is over) is
        waited out: the plant's step is where the period means arrived at the final frequency (not yet:
        now), and its transient must decay from there."""
        cfg = self.config
        plant = self._plant_model(now)
        drive = self._drive(d, now)
        tail = drive.tail if drive is not None else None
        t_step = d.t_start
        d.unsettled = ""
        if drive is not None and tail is None:
            t_step = drive.arrived_s if math.isfinite(drive.arrived_s) else now
            d.unsettled = drive.unsettled
        free = None
        if plant is not None:
            waited = drive is not None and tail is None
            free = (
                self._approach_response(plant, d, t_step) if waited else plant.step(d.from_hz, d.frequency_hz)
            )
        d.transient = DwellTransient(d.frequency_hz, t_step, plant, free, tail)
        window = self._min_window_s(d.frequency_hz)
        if plant is None:
            d.settle_predicted_s, d.min_window_s = math.nan, window
            d.t_window = max(d.t_window, d.t_checked, t_step)
            return
        plan = d.transient.plan(cfg.transient_fit, cfg.settle_bias_rel, window, cfg.max_variance_inflation)
        d.settle_predicted_s = max(t_step - d.t_start, 0.0) + plan.settle_s
        d.min_window_s, d.fit_modes = plan.window_s, plan.fit_modes
        # a better prediction may move the start earlier, never before what a failed data check allows
        d.t_window = max(d.t_checked, d.t_start + d.settle_predicted_s)

    def _approach_response(self, plant: PlantModel, d: _Dwell, t_end: float) -> FreeResponse:
        """The plant's free response left at ``t_end`` by the cam's measured approach (period means: the
        noise averaged, the ripple cancelled) from APPROACH_HISTORY_S before the step's midpoint on."""
        t, f = self._cam_hz(d.t_start - APPROACH_HISTORY_S, t_end)
        smooth = np.maximum(centred_means(t, f, 1.0 / d.frequency_hz), self.config.min_frequency_hz)
        if t.size < 2:
            return plant.step(d.from_hz, d.frequency_hz)
        return plant.approach(t, smooth)

    def _drive(self, d: _Dwell, now: float) -> DriveFit | None:
        """The cam's approach since the dwell's step (None without a fresh cam stream)."""
        if not self._cam_fresh(now):
            return None
        t, f = self._cam_hz(d.t_start, now)
        recent = self._cam_period_mean(now, d.frequency_hz)
        return fit_drive_tail(t, f, d.t_start, self.config.steady_tolerance * d.frequency_hz, recent)

    def _cam_period_mean(self, now: float, frequency_hz: float) -> float:
        """The cam frequency [Hz] as a time-weighted mean over the last whole period (at least
        ``cam_window_s``): ripple at the cam frequency and its harmonics cancel; ``frequency_hz`` without
        two samples."""
        span = max(self.config.cam_window_s, 1.0 / frequency_hz)
        t, f = self._cam_hz(now - span, now)
        if t.size < 2:
            return frequency_hz
        return mean_between(t, f, float(t[0]), float(t[-1]))

    def _settled_hz(self, d: _Dwell, now: float) -> float:
        """The frequency the cam settled on in the dwell: the mean cam speed from the window start to
        the start of the last confirming check's data, at least one cam window of it (the next step's ramp
        can already be in that check's window); the dwell's first median without a cam."""
        if not self._cam_fresh(now) or not math.isfinite(d.t_confirmed):
            return d.frequency_hz
        start = max(d.t_start, min(d.t_window, d.t_confirmed - self.config.cam_window_s))
        t, f = self._cam_hz(start, d.t_confirmed)
        if t.size < 2:
            return _median(f) if f.size else d.frequency_hz
        return mean_between(t, f, float(t[0]), float(t[-1]))

    def _usable_end(self, d: _Dwell, now: float) -> float:
        """Where the data at the dwell's frequency ends: the end of the last period window (from the window
        start on) whose mean cam frequency is within a twentieth of a step (or its own noise) of the frequency
        it settled on (``now`` if the cam is still there; no cam: the start of the data that last confirmed
        it)."""
        if self._cam_fresh(now):
            t, f = self._cam_hz(d.t_start, now)
            if t.size < 2:
                return d.t_start
            settled = self._settled_hz(d, now)
            floor = 0.05 * self.config.frequency_step_rel * d.frequency_hz
            start = max(d.t_start, min(d.t_window, now))
            confirmed = t <= max(d.t_confirmed, start + 2.0 / settled)  # the noise of the steady part only
            _, tolerance = (
                band(t[confirmed], f[confirmed], settled, floor) if confirmed.sum() > 1 else (0, floor)
            )
            end = steady_until_s(t, f, start, settled, tolerance)
            return now if end >= t[-1] else end
        return d.t_confirmed if math.isfinite(d.t_confirmed) else d.t_start

    def _close_dwell(self, now: float, why: str, usable: bool = True, changed: bool = True) -> None:
        """The dwell ends: give its point from the steady data it has (if not done yet; up to where the
        frequency ``changed``, else up to ``now``), and record the dwell."""
        d = self._dwell
        if d is None:
            return
        self._dwell = None
        settled_hz = self._settled_hz(d, now)
        if d.point is None and usable:
            self._last_chance(d, self._usable_end(d, now) if changed else now, why)
        elif d.point is None:
            d.reason = why
        self._record(d, now, settled_hz)

    def _last_chance(self, d: _Dwell, t1: float, why: str) -> None:
        """Emit the dwell's point on [t_window, t1] if that is enough steady data; else say why not."""
        window = self._min_window_s(d.frequency_hz)
        have = t1 - d.t_window
        if have < window - TIME_TOLERANCE_S and self._start_with_modes(d, t1, window):
            have = t1 - d.t_window
        if have < window - TIME_TOLERANCE_S:
            after = "after the predicted settle" if math.isfinite(d.settle_predicted_s) else "after the step"
            if d.rejected_checks:
                after = (
                    f"after the window start, which {d.rejected_checks} failed steady-state test(s) moved on "
                    f"(last: {d.last_rejection})"
                )
            d.reason = (
                f"too short ({why}): {max(have, 0.0):.3g} s of data {after} "
                f"({d.t_window - d.t_start:.3g} s in), {window:.3g} s needed"
            )
            if d.unsettled:
                d.reason = (
                    f"too short ({why}): {d.unsettled}, so no window could start ({window:.3g} s needed)"
                )
            return
        if d.state == "settling":
            try:
                result = self._steady_test(d, d.t_window, t1)
            except (ValueError, np.linalg.LinAlgError) as exc:
                d.reason = f"no fit ({why}): {exc}"
                return
            if not result.steady:
                d.reason = f"not steady ({why}): {result.reason}"
                return
        try:
            m = self._measure(d, d.t_window, t1)
        except (ValueError, np.linalg.LinAlgError) as exc:
            d.reason = f"no fit ({why}): {exc}"
            return
        self._emit(d, m.point)

    def _start_with_modes(self, d: _Dwell, t1: float, window: float) -> bool:
        """A dwell that ends too soon for its planned window: start earlier with the plant's ringing modes
        fitted beside the sine (their leftover then decays with the fast pole only), if that leaves the
        minimum window before ``t1``. The point's covariance carries what the mode columns cost; the data
        check still judges the window. True when the window start moved."""
        tr = d.transient
        if not self.config.transient_fit or tr is None or not tr.ringing_modes() or d.fit_modes:
            return False
        start = max(d.t_checked, tr.t_step_s)
        start = max(start, tr.t_step_s + tr.settle_s(True, self.config.settle_bias_rel, t1 - start, True))
        if t1 - start < window - TIME_TOLERANCE_S or start >= d.t_window:
            return False
        d.t_window, d.fit_modes = start, True
        return True

    def _record(self, d: _Dwell, now: float, settled_hz: float) -> None:
        p = d.point
        window = self._dwell_window_s(d)
        if p is not None:
            span = p.t_end_s - p.t_start_s
            window = max(window, span * (p.mt1_std / p.mt1 / self.config.target_rel_std) ** 2)
        else:
            self.dwells_without_point += 1
        f = p.frequency_hz if p is not None else settled_hz
        rec = DwellRecord(
            frequency_hz=f,
            lambda_=f / self.config.natural_frequency_hz,
            t_start_s=d.t_start,
            t_end_s=now,
            settle_predicted_s=d.settle_predicted_s,
            min_window_s=window,
            window_start_s=p.t_start_s if p is not None else math.nan,
            window_end_s=p.t_end_s if p is not None else math.nan,
            point=p is not None,
            converged=bool(p is not None and p.converged),
            mt1=p.mt1 if p is not None else math.nan,
            mt1_std=p.mt1_std if p is not None else math.nan,
            reason=d.reason,
        )
        self._pending_dwells.append(rec)
        self.status.update(
            dwells=self.status.get("dwells", 0) + 1,
            dwells_without_point=self.dwells_without_point,
            last_dwell=f"{d.frequency_hz:.4g} Hz: {d.reason}",
        )

    # ----- settling and measuring -----
    def _settle(self, d: _Dwell, now: float) -> None:
        cfg = self.config
        self._predict_settle(d, now)
        self._trim(
            min(d.t_start - APPROACH_HISTORY_S, d.t_window, now - self._base_span_s(d.frequency_hz)) - 1.0
        )
        model = math.isfinite(d.settle_predicted_s)
        span = self._dwell_window_s(d) if model else cfg.steady_cycles / d.frequency_hz
        if now - d.t_window < span - TIME_TOLERANCE_S:
            left = d.t_window + span - now
            waiting = d.unsettled or f"{left:.2g} s to the first steady-state test"
            self._set_state("settling", f"settling: {waiting}")
            return
        try:
            result = self._steady_test(d, d.t_window, now)
        except (ValueError, np.linalg.LinAlgError) as exc:
            self._set_state("settling", f"settling: {exc}")
            return
        self.status.update(steady_trend_z=result.trend_z, steady_chi2=result.chi2_per_dof)
        if result.steady or now - d.t_start > cfg.max_settle_s:
            d.state, d.steady = "measuring", result.steady
            if not model:  # no settle prediction: the first half of the tested cycles is the guard band
                d.t_window = 0.5 * (d.t_window + now)
            self._set_state("measuring", "measuring" if result.steady else f"settle timeout: {result.reason}")
        else:
            d.t_window = d.t_checked = max(d.t_window + 1.0 / d.frequency_hz, now - span)
            d.rejected_checks, d.last_rejection = d.rejected_checks + 1, result.reason
            self._set_state("settling", f"settling: {result.reason}")

    def _check_measurement(self, d: _Dwell, now: float) -> None:
        cfg = self.config
        elapsed = now - d.t_window
        if elapsed < min(self._dwell_window_s(d), cfg.max_dwell_s) - TIME_TOLERANCE_S:
            return
        try:
            m = self._measure(d, d.t_window, now)
        except (ValueError, np.linalg.LinAlgError) as exc:
            self._set_state("measuring", f"measuring: {exc}")
            return
        rel = m.point.mt1_std / m.point.mt1
        self.status.update(mt1_rel_std=rel, variance_inflation=m.variance_inflation)
        if m.point.converged or elapsed >= cfg.max_dwell_s:
            self._emit(d, m.point)
            return
        # rel std falls as 1/sqrt(T): skip measurements (not the frequency checks) until the target is
        # about to be reached; the next measurement is at the first grid time at or after that
        needed = elapsed * (rel / cfg.target_rel_std) ** 2
        target = min(d.t_window + 0.9 * needed, d.t_window + cfg.max_dwell_s)
        period = cfg.update_period_s
        d.measure_at = period * math.ceil(target / period - 1e-9)

    def _emit(self, d: _Dwell, point: TransmissibilityPoint) -> None:
        self._pending.append(point)
        d.point, d.state = point, "done"
        d.reason = "point converged" if point.converged else "point (did not reach target_rel_std)"
        self._set_state("idle", f"point at {point.frequency_hz:.4g} Hz done")

    # ----- fits -----
    def _transient_model(
        self, d: _Dwell, t0: float
    ) -> tuple[tuple[Modulation | None, Modulation | None], list[Decay]]:
        """The transient-aware fit's drive modulations (u, x) and x's decays (ringing modes, when planned)."""
        if not self.config.transient_fit or d.transient is None:
            return (None, None), []
        return d.transient.modulations(), (d.transient.decays(t0) if d.fit_modes else [])

    def _fits(self, d: _Dwell, t0: float, t1: float) -> tuple[SineFit, SineFit, float, list[Decay]]:
        """u and x fits on [t0, t1] at the frequency refined on u: (fu, fx, f_std, x's decays); the
        transient-aware fit models the drive (u and x) and, when planned, the ringing modes (x)."""
        cfg = self.config
        tu, u = self._base.window(t0, t1)
        tx, x = self._sprung.window(t0, t1)
        (mu, mx), decays = self._transient_model(d, t0)
        f, f_std = refine_frequency(tu, u, self._seed_hz(d, t0, t1), cfg.harmonics, modulation=mu)
        t_ref = 0.5 * (t0 + t1)
        fu = fit_sine(tu, u, f, t_ref, cfg.harmonics, modulation=mu)
        fx = fit_sine(tx, x, f, t_ref, cfg.harmonics, decays=decays, modulation=mx)
        return fu, fx, f_std, decays

    def _seed_hz(self, d: _Dwell, t0: float, t1: float) -> float:
        """Where the frequency fit on [t0, t1] starts: the median cam speed there (the base moves at the
        cam's speed), else the frequency the dwell opened at. A dwell may open before the cam has arrived
        (within a step of where it settles), and a T-long fit only finds a frequency within about 1/(4 T)
        of its start: 0.004 Hz for a 60-s window."""
        _, f = self._cam_hz(t0, t1)
        return _median(f) if f.size else d.frequency_hz

    def _steady_test(self, d: _Dwell, t0: float, t1: float) -> SteadyState:
        """The data check: per-cycle ratio and phase on [t0, t1] show no trend and no excess scatter
        (transient-aware: each cycle fitted with the modelled drive terms, after removing the fitted
        ringing modes, so a wrong model shows as a trend)."""
        cfg = self.config
        tu, u = self._base.window(t0, t1)
        tx, x = self._sprung.window(t0, t1)
        fu, fx, _, decays = self._fits(d, t0, t1)
        if decays:
            x = x - decay_columns(tx, decays) @ fx.decay_coefficients_m
        modulations, _ = self._transient_model(d, t0)
        ringing = self._ringing_left(d, tx, x, fx, t0, t1, modulations[1]) if not decays else ""
        if ringing:
            return SteadyState(False, 0, math.nan, math.nan, ringing)
        est = cycle_estimates(tu, u, tx, x, fu.frequency_hz, t0, t1, cfg.harmonics, modulations)
        if est.base_amplitude_m.size and float(np.median(est.base_amplitude_m)) < cfg.min_base_amplitude_m:
            return SteadyState(
                False, est.t_mid_s.size, math.nan, math.nan, "base amplitude below min_base_amplitude_m"
            )
        return steady_state_test(est, cfg.steady_tolerance, min_blocks=2)

    def _ringing_left(
        self,
        d: _Dwell,
        tx: np.ndarray,
        x: np.ndarray,
        fx: SineFit,
        t0: float,
        t1: float,
        modulation: Modulation | None,
    ) -> str:
        """The model's ringing modes fitted beside the sine on [t0, t1]: a mode whose amplitude is
        significant (chi-square, 2 dof, above RINGING_CHI2) and whose amplitude, less twice its standard
        deviation, would still bias the window by more than settle_bias_rel is a transient the model did
        not predict (a rig unlike it); '' when none is left. Near resonance the mode's column is close to
        the forced sine's and its amplitude uncertain: the lower bound keeps that from alarming."""
        if d.transient is None:
            return ""
        decays = d.transient.decays(t0)
        if not decays:
            return ""
        fit = fit_sine(
            tx, x, fx.frequency_hz, fx.t_ref_s, self.config.harmonics, decays=decays, modulation=modulation
        )
        for i, decay in enumerate(decays):
            c = fit.decay_coefficients_m[2 * i : 2 * i + 2]
            cov = fit.decay_covariance_m2[2 * i : 2 * i + 2, 2 * i : 2 * i + 2]
            chi2 = float(c @ np.linalg.solve(cov, c))
            low = max(0.0, math.hypot(*c) - 2.0 * math.sqrt(float(np.linalg.eigvalsh(cov).max())))
            bias = low / fit.amplitude_m * window_bias_factor(decay.rate_per_s, t1 - t0)
            if chi2 > RINGING_CHI2 and bias > self.config.settle_bias_rel:
                return (
                    f"ringing at {decay.angular_frequency_rad_s / (2 * math.pi):.3g} Hz left "
                    f"({bias:.1e} of Mt1 over the window, chi2 {chi2:.0f})"
                )
        return ""

    def _measure(self, d: _Dwell, t0: float, t1: float) -> _Measurement:
        cfg = self.config
        fu, fx, f_std, _ = self._fits(d, t0, t1)
        fitted = transfer(fu, fx)
        tr = self._with_frequency_error(fitted, f_std, t1)
        low, high = tr.ratio_ci95
        pressure, zeta_a, k = self._operating_point(t0, t1)
        crb = fu.bound_var_m2 / fu.amplitude_m**2 + fx.bound_var_m2 / fx.amplitude_m**2
        inflation = (fitted.ratio_std / fitted.ratio) ** 2 / crb
        self.status.update(snr_base_db=fu.snr_db, snr_sprung_db=fx.snr_db, thd_base=fu.thd, thd_sprung=fx.thd)
        converged = (
            fitted.ratio_std / fitted.ratio <= cfg.target_rel_std
            and inflation <= cfg.max_variance_inflation
            and t1 - t0 >= self._min_window_s(d.frequency_hz) - TIME_TOLERANCE_S
        )
        f = fu.frequency_hz
        point = TransmissibilityPoint(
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
            steady=float(d.steady),
            converged=float(converged),
        )
        return _Measurement(point, inflation)

    def _with_frequency_error(self, fitted: Transfer, f_std_hz: float, t: float) -> Transfer:
        """The point's uncertainty with its frequency's: the ratio and phase measured belong to the true
        frequency, reported at the fitted one, so the model's slopes there times ``f_std_hz`` add (in
        quadrature; near resonance they are a large share of a short window's). Unchanged without a model."""
        plant = self._plant_model(t)
        if plant is None or not math.isfinite(f_std_hz):
            return fitted
        slope_ratio, slope_phase = plant.slopes(fitted.frequency_hz)
        return replace(
            fitted,
            ratio_std=math.hypot(fitted.ratio_std, slope_ratio * f_std_hz),
            phase_std_rad=math.hypot(fitted.phase_std_rad, slope_phase * f_std_hz),
        )

    # ----- frequency, operating point, memory -----
    def _excitation_frequency(self, now: float) -> tuple[float, float] | None:
        """(frequency [Hz], start of the data it was found from [s]) at ``now``; None = excitation off."""
        cfg = self.config
        last_cam = self._cam.last_before(now)
        if last_cam is not None and last_cam[0] >= now - cfg.cam_timeout_s:
            t_seen = now - cfg.cam_window_s
            _, speed = self._cam.window(t_seen, now)
            if speed.size:  # the median of the cam window, then the mean over the last whole period
                f = abs(_median(speed)) / (2.0 * math.pi)
                if f >= cfg.min_frequency_hz:
                    t_seen = min(t_seen, now - 1.0 / f)
                    f = self._cam_period_mean(now, f)
            else:  # a slow cam stream: its last sample before now
                t_seen, f = last_cam[0], abs(last_cam[1]) / (2.0 * math.pi)
            self.status.update(frequency_source="cam")
            return (f, t_seen) if f >= cfg.min_frequency_hz else None
        self.status.update(frequency_source="base")
        f_point = self._dwell.frequency_hz if self._dwell is not None else math.nan
        span = self._base_span_s(f_point)
        t, u = self._base.window(now - span, now)
        if t.size < 4 * n_parameters(cfg.harmonics) or t[-1] - t[0] < min(0.5 * span, 1.5):
            return None
        try:
            fit = None
            if math.isfinite(f_point):  # cheap path: the frequency has not moved far
                fit = self._frequency_fit(t, u, f_point)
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

    def _base_span_s(self, frequency_hz: float) -> float:
        """Data span [s] the frequency is found from without a cam: 3 s or ``steady_cycles``."""
        return max(3.0, self.config.steady_cycles / frequency_hz if math.isfinite(frequency_hz) else 0.0)

    def _frequency_fit(self, t: np.ndarray, u: np.ndarray, f0: float) -> SineFit:
        f, _ = refine_frequency(t, u, f0, self.config.harmonics)
        return fit_sine(t, u, f, harmonics=self.config.harmonics)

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
