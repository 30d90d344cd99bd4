"""What is left of a frequency step, and when a window may start: the dwell's transient model.

Two things ring after the cam frequency steps from f_a to f_b:
- the plant's free response at its poles (:mod:`airdamper_rig.model.poles`, from the physical model at the
  measured operating point), as if the step happened when the cam frequency crossed the midpoint;
- the drive's approach: the cam speed settles on f_b with its own decay (motor lag), f(t) = f_b +
  d exp(-r (t - t0)), measured on /cam/joint_state. The base then lags the f_b sinusoid by the phase
  dtheta(t) = 2 pi d / r exp(-r (t - t0)), so u = U sin(w t + p + dtheta) = U [sin (1 - dtheta^2/2 ...) +
  cos (dtheta - dtheta^3/6 ...)]: order n of dtheta decays at n r, and the plant passes it with
  H(j w - n r) instead of H(j w), which a sine fit at w reads as a relative bias up to
  dtheta^n / n! |H(j w - n r) / H(j w) - 1| (times the window average of its envelope).

A plain sine fit sees all of these. The transient-aware fit models them instead:
- the drive exactly in u (the base follows the cam: its harmonics at the measured phase w t + dtheta(t)) and
  through the model in x (the fundamental times sum_n H(j w - n r) / H(j w) (j dtheta)^n / n!), with no
  extra parameter, so it costs no variance; what is left is the model's error in those ratios, taken as
  MODEL_TRUST of the plain bias;
- the plant's ringing modes by a free damped sinusoid each in x (two parameters per mode). Near resonance
  such a column is hard to tell from the forced sine over a short window, so the fit carries them only
  when that is faster: :meth:`DwellTransient.plan` compares starting early with the modes in the fit
  (and a window long enough that they cost at most the allowed variance inflation) against waiting for
  them to die out.
The settle time is when the leftover bias, averaged over the window, falls below the tolerance.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from airdamper_rig.estimation.cam_track import cam_arrival, centred_means, quantum_hz
from airdamper_rig.estimation.sinefit import Decay, Modulation
from airdamper_rig.model.damper import damper_properties
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.poles import (
    FreeResponse,
    frf_polynomials,
    settle_time_s,
    step_free_response,
    trajectory_free_response,
)

INFLATION_GRID = 2000  # samples of the continuous Gram matrix in :func:`mode_inflation`

DRIVE_ORDERS = 4  # orders of dtheta in the drive model and the bias bound (dtheta^5 / 120 is left)
MODEL_TRUST = 0.1  # the modelled drive response is taken to be right to this fraction of its effect
MIN_TAIL_SAMPLES = 5
MAX_TAIL_RATE_PER_S = 200.0  # a faster cam approach than this is a step (nothing left to fit)
MAX_REFERENCE_PHASE_RAD = 1e50  # a drive tail's phase traced back to the step is capped here (no overflow)


@dataclass(frozen=True)
class PlantModel:
    """The physical three-element model at one operating point: X1/U = N(s)/D(s), s in units of w1."""

    num: np.ndarray
    den: np.ndarray
    natural_frequency_rad_s: float

    @classmethod
    def at(cls, geometry: RigGeometry, natural_frequency_hz: float, k: float, zeta_a: float) -> PlantModel:
        """At the operating point (k, zeta_a); k = zeta_a = 0 marks the rig without the damper (case 1)."""
        model = "case1" if k == 0.0 and zeta_a == 0.0 else "physical"
        num, den = frf_polynomials(
            model, k, zeta_a, geometry.system_damping_ratio, geometry.tank_volume_ratio
        )
        return cls(num, den, 2.0 * math.pi * natural_frequency_hz)

    @classmethod
    def at_pressure(
        cls, geometry: RigGeometry, natural_frequency_hz: float, pressure_pa: float
    ) -> PlantModel:
        props = damper_properties(geometry, pressure_pa)
        return cls.at(geometry, natural_frequency_hz, float(props.k), float(props.zeta_a))

    def response(self, s_rad_s: complex) -> complex:
        """H at the complex frequency s [rad/s]."""
        s = s_rad_s / self.natural_frequency_rad_s
        return complex(np.polyval(self.num, s) / np.polyval(self.den, s))

    def slopes(self, frequency_hz: float) -> tuple[float, float]:
        """d|H|/df [1/Hz] and d arg(H)/df [rad/Hz] at ``frequency_hz`` (central differences)."""
        step = 1e-4 * frequency_hz
        high, low = (self.response(2j * math.pi * (frequency_hz + d)) for d in (step, -step))
        return (abs(high) - abs(low)) / (2 * step), float(np.angle(high / low)) / (2 * step)

    def approach(self, t_s: np.ndarray, frequency_hz: np.ndarray) -> FreeResponse:
        """Free response left at ``t_s[-1]`` by the excitation frequency having followed ``frequency_hz``
        (steady before ``t_s[0]``, held between samples; all > 0)."""
        w1_hz = self.natural_frequency_rad_s / (2.0 * math.pi)
        return trajectory_free_response(
            self.num, self.den, self.natural_frequency_rad_s, t_s, np.asarray(frequency_hz) / w1_hz
        )

    def step(self, from_hz: float, to_hz: float) -> FreeResponse:
        """Free response of a phase-continuous step from ``from_hz`` (<= 0: from rest) to ``to_hz``."""
        w1_hz = self.natural_frequency_rad_s / (2.0 * math.pi)
        return step_free_response(
            self.num, self.den, self.natural_frequency_rad_s, from_hz / w1_hz, to_hz / w1_hz
        )


@dataclass(frozen=True)
class DriveTail:
    """The cam frequency's approach: f(t) = f_final + delta_hz exp(-rate_per_s (t - t0_s))."""

    t0_s: float
    delta_hz: float
    rate_per_s: float

    def phase_rad(self, t_s: np.ndarray | float) -> np.ndarray:
        """dtheta(t) = -2 pi delta / r exp(-r (t - t0)): the base's phase minus the final sinusoid's [rad]."""
        return (
            -2.0
            * math.pi
            * self.delta_hz
            / self.rate_per_s
            * np.exp(-self.rate_per_s * (np.asarray(t_s) - self.t0_s))
        )


@dataclass(frozen=True)
class DriveFit:
    """What the cam samples since the step say about the approach: the fitted tail (None when it is over,
    or does not look like one exponential), the final frequency, from when on the period means stay at it
    (the approach is over there, whatever its shape; NaN: not yet), and the speed's noise per sample."""

    tail: DriveTail | None
    final_hz: float
    arrived_s: float
    noise_hz: float = 0.0
    unsettled: str = ""  # why the approach is not over yet (cam_track.CamArrival.unsettled)


TAIL_RATES_PER_S = np.geomspace(0.2, MAX_TAIL_RATE_PER_S, 80)  # the exponential fit's rate grid [1/s]
WHITENESS_SIGMA = 4.0  # residual variance over difference variance beyond 1 + this * sqrt(5 / n): not one


def fit_drive_tail(
    t_s: np.ndarray, frequency_hz: np.ndarray, t_from_s: float, floor_hz: float, recent_hz: float
) -> DriveFit:
    """Fit f(t) = f_final + d exp(-r (t - t0)) + ripple (the cam frequency and twice it) to the cam samples
    from ``t_from_s`` on, starting where the observed approach is half done (a ramp before that is not
    exponential): least squares in the linear terms for each r of a grid, then the best r refined on its
    neighbours. ``recent_hz`` is the latest speed (where the approach seems to end); ``floor_hz`` the
    smallest frequency tolerance of the arrival (:func:`cam_track.cam_arrival`).

    The tail is kept when the fit leaves white residuals (their variance over that of their differences
    within the noise of 1: an exponential describes the approach as well as the noise lets one tell) or
    residuals within half of ``floor_hz`` rms (a smooth speed that one exponential follows that closely),
    and its amplitude is above ``floor_hz``; otherwise ``arrived_s`` says from when on the approach is
    over."""
    keep = t_s >= t_from_s
    t, f = t_s[keep], frequency_hz[keep]
    if t.size < MIN_TAIL_SAMPLES:
        return DriveFit(None, recent_hz, math.nan)
    arrival = cam_arrival(t, f, recent_hz, floor_hz)
    smooth = centred_means(t, f, 1.0 / recent_hz)
    gap = np.abs(smooth - recent_hz)
    spread = float(gap.max() - gap.min())
    half = int(np.flatnonzero(gap <= gap.min() + 0.5 * spread)[0]) if spread > floor_hz else 0
    waited = DriveFit(None, arrival.final_hz, arrival.arrived_s, arrival.noise_hz, arrival.unsettled)
    fit = _best_exponential(t[half:], f[half:], recent_hz, 0.5 * floor_hz)
    if fit is None:
        return waited
    tail, final, noise = fit
    if abs(tail.delta_hz) <= floor_hz:  # nothing left to model
        return waited
    return DriveFit(tail, final, arrival.arrived_s, noise)


def _best_exponential(
    t: np.ndarray, f: np.ndarray, recent_hz: float, close_hz: float
) -> tuple[DriveTail, float, float] | None:
    """(tail, f_final, noise per sample) of the best fit, or None when its residuals are neither white nor
    within ``close_hz`` rms (not one exponential), its rate is at the grid's limit (a step), or the samples
    are too few."""
    if t.size < MIN_TAIL_SAMPLES + 6:  # 1, exp and ripple at f and 2 f
        return None
    tau = t - t[0]
    ones = np.ones((tau.size, 1))
    # ripple columns only over a whole period at least (shorter, they would mimic the exponential)
    fixed = np.column_stack([ones, _ripple_basis(tau, recent_hz)]) if tau[-1] * recent_hz >= 1.0 else ones
    q, _ = np.linalg.qr(fixed)
    f_left = f - q @ (q.T @ f)

    def rss(rates: np.ndarray) -> np.ndarray:
        """Residual sum of squares with exp(-r tau) beside the fixed columns, for each r (projections)."""
        e = np.exp(-np.outer(tau, rates))
        e_left = e - q @ (q.T @ e)
        norm = np.einsum("ij,ij->j", e_left, e_left)
        return np.asarray(float(f_left @ f_left) - (f_left @ e_left) ** 2 / np.maximum(norm, 1e-300))

    i = int(np.argmin(rss(TAIL_RATES_PER_S)))
    lo, hi = TAIL_RATES_PER_S[max(i - 1, 0)], TAIL_RATES_PER_S[min(i + 1, TAIL_RATES_PER_S.size - 1)]
    refined = np.geomspace(lo, hi, 21)
    rate = float(refined[int(np.argmin(rss(refined)))])
    basis = np.column_stack([fixed[:, :1], np.exp(-rate * tau), fixed[:, 1:]])
    coef, *_ = np.linalg.lstsq(basis, f, rcond=None)
    resid = f - basis @ coef
    noise_var = max(float(np.mean(np.diff(resid) ** 2) / 2.0), quantum_hz(f) ** 2 / 12.0)
    misfit = float(np.mean(resid**2))
    white = misfit <= noise_var * (1.0 + WHITENESS_SIGMA * math.sqrt(5.0 / t.size))
    if not (white or misfit <= close_hz**2) or rate >= MAX_TAIL_RATE_PER_S:
        return None
    return DriveTail(float(t[0]), float(coef[1]), rate), float(coef[0]), math.sqrt(noise_var)


def _ripple_basis(tau: np.ndarray, frequency_hz: float) -> np.ndarray:
    w = 2.0 * math.pi * frequency_hz * tau
    return np.column_stack([np.cos(w), np.sin(w), np.cos(2 * w), np.sin(2 * w)])


def mode_inflation(pole_rad_s: complex, frequency_hz: float, window_s: float) -> float:
    """Variance inflation of the fundamental's amplitude when a free damped sinusoid at ``pole_rad_s``
    (two columns, starting at the window start) is fitted beside it over ``window_s`` (continuous-time
    Gram matrix of cos, sin, 1, t and the two mode columns; the larger of the cos and sin inflations)."""
    tau, base, without = _plain_gram(frequency_hz, window_s)
    envelope = np.exp(pole_rad_s.real * tau)
    full = np.array(
        [*base, envelope * np.cos(pole_rad_s.imag * tau), envelope * np.sin(pole_rad_s.imag * tau)]
    )
    with_modes = np.linalg.inv(full @ full.T)
    out = 1.0
    for i in (0, 1):
        out = max(out, float(with_modes[i, i] / without[i]))
    return out


@functools.lru_cache(maxsize=256)
def _plain_gram(frequency_hz: float, window_s: float) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """What :func:`mode_inflation` needs of the window without the mode: its time grid [s], the rows cos,
    sin, 1, t, and the diagonal (cos, sin) of their Gram matrix's inverse. The same for every pole of a
    dwell, so computed once (the planner asks for each mode and for each window it tries)."""
    tau = np.linspace(0.0, window_s, INFLATION_GRID)
    w = 2.0 * math.pi * frequency_hz
    centred = tau - 0.5 * window_s
    base = np.array([np.cos(w * centred), np.sin(w * centred), np.ones_like(tau), centred])
    inverse = np.linalg.inv(base @ base.T)
    tau.flags.writeable = base.flags.writeable = False  # shared by the cache
    return tau, base, (float(inverse[0, 0]), float(inverse[1, 1]))


@dataclass(frozen=True)
class WindowPlan:
    """When the window may start (``settle_s`` after the step), how long it must be at least, and whether
    the fit carries the plant's ringing modes."""

    settle_s: float
    window_s: float
    fit_modes: bool


@dataclass(frozen=True)
class DwellTransient:
    """Everything known about one dwell's transient: the plant's free response after the step (at the
    midpoint crossing ``t_step_s``), the drive tail, and the model that weighs the drive orders."""

    frequency_hz: float
    t_step_s: float
    plant: PlantModel | None
    free: FreeResponse | None
    tail: DriveTail | None

    @functools.cached_property
    def _ratios(self) -> list[complex]:
        """rho_n = H(j w - n r) / H(j w) for n = 0..DRIVE_ORDERS (all 1 without a model); worked out once
        per transient (each settle time the planner tries needs them)."""
        if self.tail is None:
            return []
        if self.plant is None:
            return [1.0 + 0j] * (DRIVE_ORDERS + 1)
        w = 2.0 * math.pi * self.frequency_hz
        h = self.plant.response(1j * w)
        return [self.plant.response(1j * w - n * self.tail.rate_per_s) / h for n in range(DRIVE_ORDERS + 1)]

    def _drive_modes(self, scale: float) -> tuple[list[complex], list[float]]:
        if self.tail is None:
            return [], []
        # the tail's phase traced back to the step (a fast tail that starts late is huge there: capped, as
        # only its decay to the window start matters)
        back = self.tail.rate_per_s * (self.tail.t0_s - self.t_step_s)
        theta = 2.0 * math.pi * abs(self.tail.delta_hz) / self.tail.rate_per_s * math.exp(min(back, 115.0))
        theta = min(theta, MAX_REFERENCE_PHASE_RAD)
        rho = self._ratios
        poles, amps = [], []
        for n in range(1, DRIVE_ORDERS + 2):
            # without a model, the response to order n may differ from H(j w) by its own size
            mismatch = abs(rho[n] - 1.0) if n <= DRIVE_ORDERS and self.plant is not None else 1.0
            if n > DRIVE_ORDERS:
                mismatch /= scale  # the series' remainder is not modelled at all
            poles.append(complex(-n * self.tail.rate_per_s, 0.0))
            amps.append(scale * theta**n / math.factorial(n) * mismatch)
        return poles, amps

    def leftover(self, transient_aware: bool, fit_modes: bool = False) -> FreeResponse:
        """The terms a fit leaves in its data: all of them (plain fit), or the model's error in the
        drive response and, unless ``fit_modes``, the plant's free response (transient-aware fit)."""
        poles: list[complex] = []
        amps: list[float] = []
        if self.free is not None:
            for pole, amp in zip(self.free.poles_rad_s, self.free.amplitude_rel, strict=True):
                if not (transient_aware and fit_modes and self._rings(pole)):
                    poles.append(complex(pole))
                    amps.append(float(amp))
        p, a = self._drive_modes(MODEL_TRUST if transient_aware and self.plant is not None else 1.0)
        return FreeResponse(np.array(poles + p, dtype=complex), np.array(amps + a))

    @staticmethod
    def _rings(pole: complex) -> bool:
        """The ringing (complex) modes; the fast real one of the damper's node dies within ms."""
        return abs(pole.imag) > 1e-9 * abs(pole)

    def ringing_modes(self) -> list[complex]:
        if self.free is None:
            return []
        return [complex(p) for p in self.free.poles_rad_s if self._rings(p)]

    def settle_s(
        self, transient_aware: bool, tolerance_rel: float, window_s: float, fit_modes: bool = False
    ) -> float:
        """Time after the step [s] from which a window of ``window_s`` sees at most ``tolerance_rel`` of
        leftover-transient bias."""
        return settle_time_s(self.leftover(transient_aware, fit_modes), tolerance_rel, window_s)

    def plan(
        self, transient_aware: bool, tolerance_rel: float, min_window_s: float, max_inflation: float
    ) -> WindowPlan:
        """The window that ends first: plain, or (transient-aware) with the ringing modes fitted from
        early on or left to die out."""
        wait = WindowPlan(self.settle_s(transient_aware, tolerance_rel, min_window_s), min_window_s, False)
        modes = self.ringing_modes()
        if not transient_aware or not modes:
            return wait
        window = min_window_s
        limit = wait.settle_s + wait.window_s
        while (
            window < limit
            and max(mode_inflation(p, self.frequency_hz, window) for p in modes) > max_inflation
        ):
            window *= 1.25
        early = WindowPlan(self.settle_s(True, tolerance_rel, window, fit_modes=True), window, True)
        return early if early.settle_s + early.window_s < limit else wait

    def modulations(self) -> tuple[Modulation | None, Modulation | None]:
        """(u, x) modulations of the transient-aware fit: the measured drive phase, and in x the modelled
        response to it; (None, None) without a drive tail."""
        if self.tail is None:
            return None, None
        tail, rho = self.tail, self._ratios

        def gain(t_s: np.ndarray) -> np.ndarray:
            j_theta = 1j * tail.phase_rad(t_s)
            total = np.zeros(np.shape(t_s), dtype=complex)
            term = np.ones(np.shape(t_s), dtype=complex)
            for n in range(DRIVE_ORDERS + 1):
                total += rho[n] * term
                term = term * j_theta / (n + 1)
            return total * np.exp(-j_theta)

        return Modulation(tail.phase_rad), Modulation(tail.phase_rad, gain)

    def decays(self, t0_s: float) -> list[Decay]:
        """The ringing modes as decaying terms of x for a window starting at ``t0_s``."""
        return [Decay(-p.real, p.imag, t0_s) for p in self.ringing_modes()]
