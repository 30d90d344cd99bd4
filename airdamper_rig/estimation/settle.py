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

import math
from dataclasses import dataclass

import numpy as np

from airdamper_rig.estimation.sinefit import Decay, Modulation
from airdamper_rig.model.damper import damper_properties
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.poles import FreeResponse, frf_polynomials, settle_time_s, step_free_response

INFLATION_GRID = 2000  # samples of the continuous Gram matrix in :func:`mode_inflation`

DRIVE_ORDERS = 4  # orders of dtheta in the drive model and the bias bound (dtheta^5 / 120 is left)
MODEL_TRUST = 0.1  # the modelled drive response is taken to be right to this fraction of its effect
MIN_TAIL_SAMPLES = 5
MAX_TAIL_RATE_PER_S = 200.0  # a faster cam approach than this is a step (nothing left to fit)


@dataclass(frozen=True)
class PlantModel:
    """The physical three-element model at one operating point: X1/U = N(s)/D(s), s in units of w1."""

    num: np.ndarray
    den: np.ndarray
    natural_frequency_rad_s: float

    @classmethod
    def at(cls, geometry: RigGeometry, natural_frequency_hz: float, k: float, zeta_a: float) -> PlantModel:
        num, den = frf_polynomials(
            "physical", k, zeta_a, geometry.system_damping_ratio, geometry.tank_volume_ratio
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
    or does not look like one exponential), the final frequency, and from when on the speed (each turn's
    mean) is within the noise of it (the approach is over there, whatever its shape)."""

    tail: DriveTail | None
    final_hz: float
    arrived_s: float


TAIL_RATES_PER_S = np.geomspace(0.2, MAX_TAIL_RATE_PER_S, 80)  # the exponential fit's rate grid [1/s]


def revolution_mean_hz(t_s: np.ndarray, frequency_hz: np.ndarray, revolution_hz: float) -> np.ndarray:
    """Each cam sample's trailing mean over one revolution (1 / ``revolution_hz``) [Hz]: the mean speed of
    the turn that ends there. An encoder's speed (the firmware board's) ripples once per turn with the base's
    weight and now and then reads an edge stamped late; over a whole turn both average out, a slow approach
    does not (it lags by half a turn)."""
    t, f = np.asarray(t_s, dtype=float), np.asarray(frequency_hz, dtype=float)
    if f.size == 0 or not revolution_hz > 0.0:
        return f
    sums = np.concatenate(([0.0], np.cumsum(f)))
    first = np.searchsorted(t, t - 1.0 / revolution_hz, side="right")
    first = np.minimum(first, np.arange(f.size))  # at least the sample itself
    return np.asarray((sums[1:] - sums[first]) / (np.arange(1, f.size + 1) - first))


def speed_spread_hz(frequency_hz: np.ndarray) -> float:
    """Robust spread of cam samples about their median [Hz, one sigma: 1.4826 MAD]; 0 for fewer than 3."""
    f = np.asarray(frequency_hz, dtype=float)
    if f.size < 3:
        return 0.0
    return float(1.4826 * np.median(np.abs(f - np.median(f))))


def fit_drive_tail(
    t_s: np.ndarray,
    frequency_hz: np.ndarray,
    t_from_s: float,
    noise_hz: float,
    recent_hz: float,
    turn_hz: float | None = None,
) -> DriveFit:
    """Fit f(t) = f_final + d exp(-r (t - t0)) to the cam samples from ``t_from_s`` on, starting where the
    observed approach is half done (a ramp before that is not exponential): least squares in f_final and d
    for each r of a grid, then the best r refined on its neighbours. ``recent_hz`` is the latest median
    speed (where the approach seems to end), ``turn_hz`` the mean speed over the last turn (default: the
    median; an encoder's speed ripples once per turn, and a short median sits at the ripple's phase). The
    tail is None when the approach is within ``noise_hz`` of its end (nothing left to model) or the fit
    leaves more than half the noise (not one exponential: an overshooting or stepping speed loop, or a
    rippling speed); ``arrived_s`` then says from when on it is over: from when each turn's mean speed stays
    within ``noise_hz`` of the fitted final speed, or, without a good fit, of ``turn_hz``."""
    keep = t_s >= t_from_s
    t, f = t_s[keep], frequency_hz[keep]
    if t.size < MIN_TAIL_SAMPLES:
        return DriveFit(None, recent_hz, float(t[0]) if t.size else t_from_s)
    gap = np.abs(f - recent_hz)
    half = int(np.flatnonzero(gap <= 0.5 * gap.max())[0]) if gap.max() > noise_hz else 0
    fit_t, fit_f = t[half:], f[half:]
    tau = fit_t - fit_t[0]

    def solve(rate: float) -> tuple[float, float, float]:
        basis = np.column_stack([np.ones_like(tau), np.exp(-rate * tau)])
        coef, *_ = np.linalg.lstsq(basis, fit_f, rcond=None)
        resid = fit_f - basis @ coef
        return float(resid @ resid), float(coef[0]), float(coef[1])

    tail: DriveTail | None = None
    final = recent_hz
    good = False
    if fit_t.size >= MIN_TAIL_SAMPLES:
        fits = [solve(r) for r in TAIL_RATES_PER_S]
        i = int(np.argmin([x[0] for x in fits]))
        lo, hi = TAIL_RATES_PER_S[max(i - 1, 0)], TAIL_RATES_PER_S[min(i + 1, TAIL_RATES_PER_S.size - 1)]
        (rss, f_end, delta), rate = min(
            ((solve(r), r) for r in np.geomspace(lo, hi, 21)), key=lambda x: x[0][0]
        )
        good = math.sqrt(rss / fit_t.size) <= 0.5 * noise_hz and rate < MAX_TAIL_RATE_PER_S
        if good:
            final = f_end
            if abs(delta) > noise_hz:
                tail = DriveTail(float(fit_t[0]), delta, float(rate))
    # on the mean speed of each turn (the speed's ripple and outliers cancel over it): the first sample after
    # the last one off the final frequency, less half a turn (the mean lags by that); still off at the end:
    # not arrived yet
    reference = final if good or turn_hz is None else turn_hz
    off = np.flatnonzero(np.abs(revolution_mean_hz(t, f, recent_hz) - reference) > noise_hz)
    if not off.size:
        arrived = float(t[0])
    else:
        last = min(int(off[-1]) + 1, t.size - 1)
        half_turn = 0.5 / recent_hz if recent_hz > 0.0 and last > int(off[-1]) else 0.0
        arrived = float(t[int(np.searchsorted(t, t[last] - half_turn))])  # the sample there (or after)
    return DriveFit(tail, final, arrived)


def mode_inflation(pole_rad_s: complex, frequency_hz: float, window_s: float) -> float:
    """Variance inflation of the fundamental's amplitude when a free damped sinusoid at ``pole_rad_s``
    (two columns, starting at the window start) is fitted beside it over ``window_s`` (continuous-time
    Gram matrix of cos, sin, 1, t and the two mode columns; the larger of the cos and sin inflations)."""
    tau = np.linspace(0.0, window_s, INFLATION_GRID)
    w = 2.0 * math.pi * frequency_hz
    envelope = np.exp(pole_rad_s.real * tau)
    centred = tau - 0.5 * window_s
    base = [np.cos(w * centred), np.sin(w * centred), np.ones_like(tau), centred]
    full = np.array(
        [*base, envelope * np.cos(pole_rad_s.imag * tau), envelope * np.sin(pole_rad_s.imag * tau)]
    )
    plain = np.array(base)
    out = 1.0
    for i in (0, 1):
        with_modes = np.linalg.inv(full @ full.T)[i, i]
        without = np.linalg.inv(plain @ plain.T)[i, i]
        out = max(out, float(with_modes / without))
    return out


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

    def _ratios(self) -> list[complex]:
        """rho_n = H(j w - n r) / H(j w) for n = 0..DRIVE_ORDERS (all 1 without a model)."""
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
        theta = float(abs(self.tail.phase_rad(self.t_step_s)))
        rho = self._ratios()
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
        tail, rho = self.tail, self._ratios()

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
