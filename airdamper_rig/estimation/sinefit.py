"""Least-squares sine fits on each stream's own sample times (no resampling), and the transfer ratio.

Model of one stream, with tau = t - t_ref and w = 2 pi f:
  y(t) = a1 cos(w tau) + b1 sin(w tau) + c + d tau + sum_{h=2..H} (a_h cos(h w tau) + b_h sin(h w tau)),
i.e. the fundamental is A cos(w tau + phi) with a1 = A cos phi, b1 = -A sin phi. With white noise the fit
attains the Cramer-Rao bound var(A)/A^2 = 2 sigma^2 / (N A^2) (docs/physics.md); the covariance below is
kappa sigma_hat^2 (X^T X)^-1 with sigma_hat^2 = RSS / (N - p) and kappa the noise's long-run over white
variance (:func:`noise_correlation_factor`): 1 for white noise, above 1 when the samples are closer than the
noise's correlation time, e.g. an LVDT conditioner of 250 Hz bandwidth read at 1 kHz. The sine is slow
against that time, so least squares stays efficient and only its variance needs kappa.

Transient-aware fits add decaying terms (:class:`Decay`): exp(-r (t - t0)) (cos w_d (t - t0), sin ...)
columns beside the sine, e.g. the free response at a pole of the plant. Their correlation with the
fundamental is in the same covariance, so the reported variance stays honest.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from airdamper_rig.model.geometry import check_finite, check_positive

Z95 = 1.959963984540054
"""Two-sided 95% quantile of the standard normal distribution."""


@dataclass(frozen=True)
class SineFit:
    """Fundamental (and harmonics) of one stream at a known frequency, with the fit covariance."""

    frequency_hz: float
    t_ref_s: float
    amplitude_m: float  # A of the fundamental
    phase_rad: float  # phi: y = A cos(w (t - t_ref) + phi)
    amplitude_var_m2: float
    phase_var_rad2: float
    harmonic_amplitudes_m: np.ndarray  # A_2 .. A_H
    offset_m: float
    drift_m_per_s: float
    residual_rms_m: float
    n_samples: int
    decay_coefficients_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # decay columns' betas
    decay_covariance_m2: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # and their covariance
    noise_correlation: float = 1.0  # kappa: the residuals' long-run over white variance [-]

    @property
    def bound_var_m2(self) -> float:
        """The bound 2 kappa sigma^2 / N on var(A) of an ideal fit in this noise [m^2]."""
        return 2.0 * self.noise_correlation * self.residual_rms_m**2 / self.n_samples

    @property
    def variance_inflation(self) -> float:
        """var(A) over :attr:`bound_var_m2` (>= 1 up to the noise) [-]."""
        return float(self.amplitude_var_m2 / self.bound_var_m2)

    @property
    def thd(self) -> float:
        """Total harmonic distortion sqrt(sum A_h^2) / A_1 over harmonics 2..H [-]."""
        return float(np.sqrt(np.sum(self.harmonic_amplitudes_m**2)) / self.amplitude_m)

    @property
    def snr_db(self) -> float:
        """Fundamental power over residual power, 10 log10((A^2 / 2) / sigma^2) [dB]."""
        noise = max(self.residual_rms_m, 1e-300)
        return float(10.0 * math.log10(0.5 * self.amplitude_m**2 / noise**2))


@dataclass(frozen=True)
class Transfer:
    """Ratio and phase of stream x over stream u at one frequency, with standard deviations."""

    frequency_hz: float
    ratio: float  # A_x / A_u
    phase_rad: float  # phi_x - phi_u, wrapped to (-pi, pi]
    ratio_std: float
    phase_std_rad: float

    @property
    def ratio_ci95(self) -> tuple[float, float]:
        """Normal 95% interval of the ratio."""
        return self.ratio - Z95 * self.ratio_std, self.ratio + Z95 * self.ratio_std


@dataclass(frozen=True)
class Modulation:
    """A known deviation from the steady sinusoid (e.g. the cam still approaching its frequency):
    ``phase(t)`` [rad] adds to the argument of every harmonic, ``gain(t)`` (complex, optional) multiplies
    the fundamental. The fitted amplitude and phase are those of the steady sinusoid it tends to."""

    phase: Callable[[np.ndarray], np.ndarray]
    gain: Callable[[np.ndarray], np.ndarray] | None = None

    def at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        return self.phase(t_s), (self.gain(t_s) if self.gain is not None else None)


@dataclass(frozen=True)
class Decay:
    """A decaying term of a transient-aware fit: exp(-rate (t - t0)) times cos and sin of w (t - t0)
    (one column, the exponential alone, when ``angular_frequency_rad_s`` is 0)."""

    rate_per_s: float
    angular_frequency_rad_s: float
    t0_s: float

    @property
    def n_columns(self) -> int:
        return 2 if self.angular_frequency_rad_s > 0.0 else 1


def decay_columns(t_s: np.ndarray, decays: Sequence[Decay]) -> np.ndarray:
    """The columns of ``decays`` at the sample times, shape (N, sum of n_columns)."""
    cols = []
    for d in decays:
        tau = t_s - d.t0_s
        envelope = np.exp(-d.rate_per_s * tau)
        if d.n_columns == 2:
            arg = d.angular_frequency_rad_s * tau
            cols += [envelope * np.cos(arg), envelope * np.sin(arg)]
        else:
            cols.append(envelope)
    return np.column_stack(cols) if cols else np.empty((t_s.size, 0))


def as_stream(t_s: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Sample times [s] and values as finite 1-D float arrays of one length (ValueError otherwise)."""
    t = check_finite("t_s", t_s).ravel()
    v = check_finite("samples", y).ravel()
    if t.shape != v.shape:
        raise ValueError(f"t_s and samples must have the same length, got {t.size} and {v.size}")
    return t, v


def design_matrix(
    tau_s: np.ndarray,
    frequency_hz: float,
    harmonics: int,
    drift: bool = True,
    modulation: tuple[np.ndarray, np.ndarray | None] | None = None,
) -> np.ndarray:
    """Columns cos h w tau, sin h w tau for h = 1..harmonics, then 1 and (if drift) tau [s].

    ``modulation`` = (theta, g) per sample: the argument of harmonic h is h (w tau + theta), and the
    fundamental's pair becomes Re and Im of g exp(j (w tau + theta)) (g None: 1).
    """
    arg = 2.0 * math.pi * frequency_hz * tau_s
    if modulation is not None:
        arg = arg + modulation[0]
    x = np.empty((n_parameters(harmonics, drift), tau_s.size))  # rows, transposed at the end
    c, s = x[:harmonics], x[harmonics : 2 * harmonics]
    np.cos(arg, out=c[0])
    np.sin(arg, out=s[0])
    for k in range(1, harmonics):  # angle addition: cos/sin of (k+1) w tau from k w tau (to ~k ulp)
        np.subtract(c[k - 1] * c[0], s[k - 1] * s[0], out=c[k])
        np.add(s[k - 1] * c[0], c[k - 1] * s[0], out=s[k])
    if modulation is not None and modulation[1] is not None:
        g = modulation[1]
        c[0], s[0] = g.real * c[0] - g.imag * s[0], g.real * s[0] + g.imag * c[0]
    x[2 * harmonics] = 1.0
    if drift:
        x[2 * harmonics + 1] = tau_s
    return x.T


def n_parameters(harmonics: int, drift: bool = True) -> int:
    """Number of fitted parameters of :func:`design_matrix`."""
    return 2 * harmonics + 1 + int(drift)


def _solve(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """beta, (X^T X)^-1 and the residuals by the normal equations, the Gram matrix scaled to unit diagonal
    to invert.

    The columns (cos/sin at distinct harmonics, 1, tau) are close to orthogonal over whole cycles, so the
    scaled Gram matrix is well conditioned and this is much cheaper than a QR of the N x p matrix.
    """
    beta, gram_inv = _normal_solve(x.T @ x, x.T @ y)
    return beta, gram_inv, y - x @ beta


RHO_LIMITS = (-0.5, 0.9)
"""Range the lag-1 noise correlation is clipped to: kappa stays within [1/3, 19]."""


def noise_correlation_factor(lag1_sq: float, lag2_sq: float) -> float:
    """kappa = (1 + rho) / (1 - rho), the long-run over white variance of AR(1) noise [-].

    ``lag1_sq`` and ``lag2_sq`` are the means of (r_(i+1) - r_i)^2 and (r_(i+2) - r_i)^2 over the
    residuals: 2 var (1 - rho) and 2 var (1 - rho^2) for AR(1) noise, so rho = lag2_sq / lag1_sq - 1.
    Differences see the noise, not a slow misfit (an unmodelled transient or drift barely changes in a
    sample), and the fit's own smooth columns cancel in them, so white noise gives kappa = 1 within about
    3 / sqrt(N). For noise of a first-order bandwidth plus white quantisation the AR(1) rule is low by about
    3 % in variance at 1 kHz behind 250 Hz, more at higher rates.
    """
    if not lag1_sq > 0.0:
        return 1.0
    rho = min(max(lag2_sq / lag1_sq - 1.0, RHO_LIMITS[0]), RHO_LIMITS[1])
    return (1.0 + rho) / (1.0 - rho)


def residual_noise_correlation(resid: np.ndarray) -> float:
    """:func:`noise_correlation_factor` of one stream's residuals, in sample order."""
    if resid.size < 3:
        return 1.0
    return noise_correlation_factor(
        float(np.mean(np.square(resid[1:] - resid[:-1]))), float(np.mean(np.square(resid[2:] - resid[:-2])))
    )


def _normal_solve(gram: np.ndarray, xty: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """beta and (X^T X)^-1 from X^T X and X^T y (inverted scaled to unit diagonal)."""
    norms = np.sqrt(np.diagonal(gram))
    scale = np.outer(norms, norms)
    gram_inv = np.linalg.inv(gram / scale) / scale
    return gram_inv @ xty, gram_inv


def fit_sine(
    t_s: ArrayLike,
    y: ArrayLike,
    frequency_hz: float,
    t_ref_s: float | None = None,
    harmonics: int = 5,
    drift: bool = True,
    decays: Sequence[Decay] = (),
    modulation: Modulation | None = None,
) -> SineFit:
    """Fit the fundamental at ``frequency_hz`` [Hz], harmonics 2..``harmonics``, offset, drift and the
    decaying terms ``decays`` (transient-aware fit).

    ``t_ref_s`` is the phase reference (default: the middle of the samples); use one common reference for
    streams whose phases are compared.
    """
    t, v = as_stream(t_s, y)
    f = float(check_positive("frequency_hz", frequency_hz))
    if harmonics < 1:
        raise ValueError(f"harmonics must be >= 1, got {harmonics}")
    q = n_parameters(harmonics, drift)
    p = q + sum(d.n_columns for d in decays)
    if t.size <= p + 1:
        raise ValueError(f"need more than {p + 1} samples for a fit with {p} parameters, got {t.size}")
    t_ref = 0.5 * (t.min() + t.max()) if t_ref_s is None else float(t_ref_s)
    tau = t - t_ref
    x = design_matrix(tau, f, harmonics, drift, modulation.at(t) if modulation is not None else None)
    if decays:
        x = np.hstack([x, decay_columns(t, decays)])
    beta, xtx_inv, resid = _solve(x, v)
    sigma2 = float(resid @ resid) / (t.size - p)
    kappa = residual_noise_correlation(resid)
    a, b = beta[0], beta[harmonics]
    amp = math.hypot(a, b)
    if amp == 0.0:
        raise ValueError(f"no component at {f} Hz in the samples (amplitude is exactly zero)")
    idx = [0, harmonics]
    cov = kappa * sigma2 * xtx_inv[np.ix_(idx, idx)]
    j_amp = np.array([a, b]) / amp
    j_phase = np.array([b, -a]) / amp**2
    harm = np.hypot(beta[1:harmonics], beta[harmonics + 1 : 2 * harmonics])
    return SineFit(
        frequency_hz=f,
        t_ref_s=t_ref,
        amplitude_m=amp,
        phase_rad=math.atan2(-b, a),
        amplitude_var_m2=float(j_amp @ cov @ j_amp),
        phase_var_rad2=float(j_phase @ cov @ j_phase),
        harmonic_amplitudes_m=harm,
        offset_m=float(beta[2 * harmonics]),
        drift_m_per_s=float(beta[2 * harmonics + 1]) if drift else 0.0,
        residual_rms_m=math.sqrt(sigma2),
        n_samples=int(t.size),
        decay_coefficients_m=np.array(beta[q:]),
        decay_covariance_m2=kappa * sigma2 * xtx_inv[q:, q:],
        noise_correlation=kappa,
    )


@dataclass(frozen=True)
class BlockFits:
    """The fundamental of each block fitted by :func:`fit_blocks` (one array element per block)."""

    amplitude_m: np.ndarray
    phase_rad: np.ndarray
    amplitude_var_m2: np.ndarray
    phase_var_rad2: np.ndarray


def fit_blocks(
    t: np.ndarray,
    y: np.ndarray,
    starts: np.ndarray,
    stops: np.ndarray,
    frequency_hz: float,
    t_ref_s: float,
    harmonics: int = 5,
    modulation: Modulation | None = None,
) -> BlockFits:
    """The fundamental of :func:`fit_sine` (with drift, and ``modulation``) on every block
    ``t[starts[i]:stops[i]]`` at once: one design matrix, zero-padded stacks and batched solves instead of
    one small fit per block.

    ``t``, ``y`` are checked (:func:`as_stream`), ``frequency_hz`` [Hz] > 0, ``t_ref_s`` [s] the common
    phase reference.
    """
    counts = np.asarray(stops, dtype=np.int64) - np.asarray(starts, dtype=np.int64)
    p = n_parameters(harmonics)
    if counts.size and counts.min() <= p + 1:
        raise ValueError(f"need more than {p + 1} samples in every block for a fit with {p} parameters")
    n_blocks, total = counts.size, int(counts.sum())
    first = np.cumsum(counts) - counts  # where each block starts among the selected rows
    block = np.repeat(np.arange(n_blocks), counts)
    pos = np.arange(total) - first[block]
    rows = pos + np.repeat(np.asarray(starts, dtype=np.int64), counts)
    mod = modulation.at(t[rows]) if modulation is not None else None
    x = design_matrix(t[rows] - t_ref_s, frequency_hz, harmonics, True, mod)
    xs = np.zeros((n_blocks, int(counts.max(initial=0)), p))
    ys = np.zeros(xs.shape[:2])
    xs[block, pos], ys[block, pos] = x, y[rows]
    gram = np.matmul(xs.transpose(0, 2, 1), xs)
    norms = np.sqrt(np.diagonal(gram, axis1=1, axis2=2))
    scale = norms[:, :, None] * norms[:, None, :]  # unit diagonal to invert, as in _solve
    gram_inv = np.linalg.inv(gram / scale) / scale
    beta = np.einsum("bij,bj->bi", gram_inv, np.einsum("bni,bn->bi", xs, ys))
    resid = ys - np.einsum("bni,bi->bn", xs, beta)  # padding rows are 0 - 0
    rss = np.einsum("bn,bn->b", resid, resid)
    kappa = _pooled_noise_correlation(resid, counts)  # a block alone is too short to estimate it
    sigma2 = kappa * rss / (counts - p)
    k = harmonics
    a, b = beta[:, 0], beta[:, k]
    c_aa, c_ab, c_bb = gram_inv[:, 0, 0], gram_inv[:, 0, k], gram_inv[:, k, k]
    amp2 = a * a + b * b
    if np.any(amp2 == 0.0):
        raise ValueError(f"no component at {frequency_hz} Hz in a block (amplitude is exactly zero)")
    return BlockFits(
        amplitude_m=np.hypot(a, b),
        phase_rad=np.arctan2(-b, a),
        amplitude_var_m2=sigma2 * (a * a * c_aa + 2.0 * a * b * c_ab + b * b * c_bb) / amp2,
        phase_var_rad2=sigma2 * (b * b * c_aa - 2.0 * a * b * c_ab + a * a * c_bb) / amp2**2,
    )


def _pooled_noise_correlation(resid: np.ndarray, counts: np.ndarray) -> float:
    """:func:`noise_correlation_factor` over zero-padded blocks of residuals (``counts`` real ones each)."""
    pos = np.arange(resid.shape[1])
    sums = []
    for lag in (1, 2):
        inside = pos[None, : resid.shape[1] - lag] < (counts - lag)[:, None]
        diff = resid[:, lag:] - resid[:, :-lag]
        sums.append(float(np.sum(np.square(diff), where=inside)) / max(int(inside.sum()), 1))
    return noise_correlation_factor(*sums)


def wrap_phase_rad(phase_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    return float(-((-phase_rad + math.pi) % (2.0 * math.pi) - math.pi))


def transfer(fit_u: SineFit, fit_x: SineFit) -> Transfer:
    """x over u: ratio A_x/A_u and phase phi_x - phi_u; variances add (independent streams)."""
    if not math.isclose(fit_u.frequency_hz, fit_x.frequency_hz, rel_tol=1e-12):
        raise ValueError(
            f"fits at different frequencies: {fit_u.frequency_hz} Hz and {fit_x.frequency_hz} Hz"
        )
    if fit_u.t_ref_s != fit_x.t_ref_s:
        raise ValueError(f"fits with different phase references: {fit_u.t_ref_s} s and {fit_x.t_ref_s} s")
    ratio = fit_x.amplitude_m / fit_u.amplitude_m
    rel_var = fit_x.amplitude_var_m2 / fit_x.amplitude_m**2 + fit_u.amplitude_var_m2 / fit_u.amplitude_m**2
    return Transfer(
        frequency_hz=fit_u.frequency_hz,
        ratio=ratio,
        phase_rad=wrap_phase_rad(fit_x.phase_rad - fit_u.phase_rad),
        ratio_std=ratio * math.sqrt(rel_var),
        phase_std_rad=math.sqrt(fit_u.phase_var_rad2 + fit_x.phase_var_rad2),
    )


def coarse_frequency_hz(
    t_s: ArrayLike, y: ArrayLike, min_hz: float = 0.2, max_hz: float | None = None
) -> float:
    """Frequency of the strongest sinusoid: peak of a direct (non-uniform) periodogram on a fine grid."""
    t, v = as_stream(t_s, y)
    if t.size < 8:
        raise ValueError(f"need at least 8 samples to find a frequency, got {t.size}")
    span = float(t.max() - t.min())
    if span <= 0.0:
        raise ValueError("samples span no time")
    if max_hz is None:
        max_hz = 0.5 * (t.size - 1) / span
    if not 0.0 < min_hz < max_hz:
        raise ValueError(f"empty frequency range [{min_hz}, {max_hz}] Hz")
    grid = np.arange(min_hz, max_hz, 0.25 / span)
    tau = t - t.mean()
    v = v - v.mean()
    power = np.empty(grid.size)
    for i in range(0, grid.size, 256):  # chunks bound the memory: 256 x N complex
        e = np.exp(-2j * math.pi * np.outer(grid[i : i + 256], tau))
        power[i : i + 256] = np.abs(e @ v) ** 2
    return float(grid[int(np.argmax(power))])


class _Model:
    """The sine model at one frequency fitted to (tau, v): design matrix, normal equations, solution;
    ``extra`` columns (decaying terms, independent of the frequency) come after the sine model's."""

    def __init__(
        self,
        tau: np.ndarray,
        v: np.ndarray,
        frequency_hz: float,
        harmonics: int,
        extra: np.ndarray,
        modulation: tuple[np.ndarray, np.ndarray | None] | None,
    ) -> None:
        self.x = np.hstack([design_matrix(tau, frequency_hz, harmonics, True, modulation), extra])
        self.gram, self.xty = self.x.T @ self.x, self.x.T @ v
        self.beta, _ = _normal_solve(self.gram, self.xty)
        self.resid = v - self.x @ self.beta
        self.rss = float(self.resid @ self.resid)


def refine_frequency(
    t_s: ArrayLike,
    y: ArrayLike,
    frequency_hz: float,
    harmonics: int = 5,
    iterations: int = 6,
    decays: Sequence[Decay] = (),
    modulation: Modulation | None = None,
) -> tuple[float, float]:
    """Gauss-Newton frequency fit of the sine model (plus ``decays``) around ``frequency_hz``:
    (f [Hz], its std [Hz], with the noise correlation of the final model's residuals).

    Steps are limited to a quarter of the resolution 1/T, and a step that raises the residual is halved, so
    a start within about 1/(4 T) of the truth converges.
    """
    t, v = as_stream(t_s, y)
    f = float(check_positive("frequency_hz", frequency_hz))
    tau = t - 0.5 * (t.min() + t.max())
    span = float(tau.max() - tau.min())
    extra = decay_columns(t, decays)
    mod = modulation.at(t) if modulation is not None else None
    p = n_parameters(harmonics) + extra.shape[1] + 1
    if t.size <= p + 1 or span <= 0.0:
        raise ValueError(f"need more than {p + 1} samples over a positive time span to fit a frequency")
    h = np.arange(1, harmonics + 1)
    f_std = math.inf
    model = _Model(tau, v, f, harmonics, extra, mod)  # at f, reused from the accepted step of each iteration
    for _ in range(iterations):
        x, beta, q = model.x, model.beta, p - 1
        # d model / d f: sum_h 2 pi h tau (b_h cos h w tau - a_h sin h w tau)
        weights = np.concatenate([beta[harmonics : 2 * harmonics] * h, -beta[:harmonics] * h])
        deriv = 2.0 * math.pi * tau * (x[:, : 2 * harmonics] @ weights)
        gram = np.empty((p, p))  # the model's Gram matrix bordered by the derivative column
        gram[:q, :q], gram[q, q] = model.gram, deriv @ deriv
        gram[:q, q] = gram[q, :q] = x.T @ deriv
        beta_aug, cov_aug = _normal_solve(gram, np.append(model.xty, deriv @ v))
        resid = v - x @ beta_aug[:q] - deriv * beta_aug[q]
        f_std = math.sqrt(max(float(resid @ resid), 0.0) / (t.size - p) * cov_aug[-1, -1])
        step = float(np.clip(beta_aug[-1], -0.25 / span, 0.25 / span))
        for _halving in range(8):
            trial = _Model(tau, v, f + step, harmonics, extra, mod)
            if trial.rss <= model.rss:
                break
            step *= 0.5
        else:
            break
        f, model = f + step, trial
        if abs(step) < 1e-3 * f_std or abs(step) < 1e-12 * f:
            break
    return f, f_std * math.sqrt(residual_noise_correlation(model.resid))
