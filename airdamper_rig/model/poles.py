"""Poles and free response of the base-excited rig models: how long a frequency step rings.

The FRFs of :mod:`airdamper_rig.model.frf` are rational in s = j lambda (time in units of 1/w1):
  X1/U = N(s) / D(s),  D = (1 + 2 zeta1 s + s^2) E(s) + F(s),  N = (1 + 2 zeta1 s) E(s) + F(s),
with Z = F / E the element impedance: E = 1, F = 0 (case 1); E = k + alpha s, F = alpha k s (paper,
Maxwell); E = K_c + k + alpha s, F = K_c (k + alpha s) (physical, K_c = Nt k), alpha = 2 sqrt(k) zeta_a.
The roots of D, times w1, are the poles [rad/s]: for the default rig a lightly damped pair near the
natural frequency (-5.24 +/- 17.7j rad/s at k 0.40, zeta_a 0.33) and, for the physical model, one fast real
pole of the damper's internal node (about -900 rad/s).

A phase-continuous step of the excitation frequency leaves the state of the old steady state, which differs
from the new one's: the difference rings down as the free response C exp(A t) dx, one decaying term per
pole. :func:`step_free_response` gives each term's amplitude relative to the new forced amplitude (the
largest over the phase at which the step happens) and :func:`settle_time_s` the time until the bias that
the leftover transient puts on a sine fit over a window falls below a tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from airdamper_rig.model.geometry import check_non_negative, check_positive

MODELS = ("case1", "paper", "physical")
STEP_PHASES = 64  # phases of the step instant searched for the largest free response


def frf_polynomials(
    model: str, k: float, zeta_a: float, zeta1: float, tank_volume_ratio: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(N, D): coefficients, highest power first, of X1/U = N(s)/D(s) in the dimensionless s = j lambda."""
    z1 = float(check_non_negative("zeta1", zeta1))
    if model == "case1":
        e, f = _poly([1.0]), _poly([0.0])
    else:
        k_ = float(check_positive("k", k))
        alpha = 2.0 * math.sqrt(k_) * float(check_positive("zeta_a", zeta_a))
        if model == "paper":
            e, f = _poly([alpha, k_]), _poly([alpha * k_, 0.0])
        elif model == "physical":
            if tank_volume_ratio is None:
                raise ValueError("tank_volume_ratio is required for model 'physical'")
            kc = float(check_positive("tank_volume_ratio", tank_volume_ratio)) * k_
            e, f = _poly([alpha, kc + k_]), _poly([kc * alpha, kc * k_])
        else:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    support = _poly([2.0 * z1, 1.0])
    num = _poly(np.polyadd(np.convolve(support, e), f))
    den = _poly(np.polyadd(np.convolve(np.polyadd(support, [1.0, 0.0, 0.0]), e), f))
    return num, den


def _poly(coefficients: ArrayLike) -> np.ndarray:
    """Polynomial coefficients (highest power first) as float, leading zeros dropped ([0.0] for none): what
    np.poly1d keeps, without its cost (the estimator builds these at every evaluation)."""
    c = np.atleast_1d(np.asarray(coefficients, dtype=float))
    nonzero = np.flatnonzero(c)
    return c[nonzero[0] :] if nonzero.size else np.zeros(1)


def poles_rad_s(
    model: str,
    k: float,
    zeta_a: float,
    zeta1: float,
    natural_frequency_rad_s: float,
    tank_volume_ratio: float | None = None,
) -> np.ndarray:
    """Poles of X1/U [rad/s], one per mode (a complex pair once, with Im > 0), slowest decay first."""
    _, den = frf_polynomials(model, k, zeta_a, zeta1, tank_volume_ratio)
    roots = np.roots(den) * float(check_positive("natural_frequency_rad_s", natural_frequency_rad_s))
    modes = roots[roots.imag >= -1e-12 * np.abs(roots)]
    return np.asarray(modes[np.argsort(-modes.real)], dtype=complex)


@dataclass(frozen=True)
class FreeResponse:
    """The transient after a frequency step: one decaying term per mode.

    ``poles_rad_s[i]`` (Im >= 0; a pair stands for both conjugates) rings with amplitude
    ``amplitude_rel[i] * exp(Re(pole) t)`` relative to the forced response amplitude at the new frequency.
    """

    poles_rad_s: np.ndarray
    amplitude_rel: np.ndarray


def _state_space(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B, C of a strictly proper N/D (controllable canonical form)."""
    den = np.asarray(den, dtype=float)
    num = np.asarray(num, dtype=float)
    n = den.size - 1
    if num.size > n:
        raise ValueError("the FRF must be strictly proper (no direct feedthrough)")
    a_n = den[0]
    a = np.zeros((n, n))
    a[0, :] = -den[1:] / a_n
    a[1:, :-1] = np.eye(n - 1)
    b = np.zeros(n)
    b[0] = 1.0
    c = np.zeros(n)
    c[n - num.size :] = num / a_n
    return a, b, c


def step_free_response(
    num: np.ndarray,
    den: np.ndarray,
    natural_frequency_rad_s: float,
    from_ratio: float,
    to_ratio: float,
) -> FreeResponse:
    """Free response left by a phase-continuous step of lambda from ``from_ratio`` to ``to_ratio``.

    ``from_ratio`` <= 0 starts from rest (the excitation switched on). The amplitude of each mode is the
    largest over the phase of the step instant, relative to |H(j to_ratio)| (the new forced amplitude).
    """
    w1 = float(check_positive("natural_frequency_rad_s", natural_frequency_rad_s))
    to_ = float(check_positive("to_ratio", to_ratio))
    a, b, c = _state_space(num, den)
    n = a.shape[0]
    eye = np.eye(n)

    def steady_state(ratio: float) -> np.ndarray:  # complex state amplitude for u = exp(j lambda tau)
        return np.linalg.solve(1j * ratio * eye - a, b.astype(complex))

    new = steady_state(to_)
    old = steady_state(float(from_ratio)) if from_ratio > 0 else np.zeros(n, dtype=complex)
    forced = abs(complex(c @ new))
    eigenvalues, vectors = np.linalg.eig(a)
    weights = np.linalg.solve(vectors, np.eye(n))  # rows: left eigenvectors
    theta = np.linspace(0.0, math.pi, STEP_PHASES, endpoint=False)
    dx = np.real(np.outer(np.exp(1j * theta), old - new))  # state mismatch at the step, per phase
    terms = (c @ vectors)[None, :] * (dx @ weights.T)  # modal output coefficients, per phase
    keep = eigenvalues.imag >= -1e-12 * np.abs(eigenvalues)
    pair = np.abs(eigenvalues.imag) > 1e-12 * np.abs(eigenvalues)
    amplitude = np.max(np.abs(terms), axis=0) * np.where(pair, 2.0, 1.0) / forced
    order = np.argsort(-eigenvalues[keep].real)
    return FreeResponse(eigenvalues[keep][order] * w1, amplitude[keep][order])


def trajectory_free_response(
    num: np.ndarray,
    den: np.ndarray,
    natural_frequency_rad_s: float,
    t_s: np.ndarray,
    ratio: np.ndarray,
) -> FreeResponse:
    """Free response left at ``t_s[-1]`` by a phase-continuous excitation whose lambda follows ``ratio``
    (held from each sample time to the next; steady at ``ratio[0]`` before ``t_s[0]``).

    Exact for that piecewise-constant lambda: in the frame that turns with the excitation, u = Re e^(j theta),
    state = Re(Z e^(j theta)), each mode q_i = (V^-1 Z)_i obeys q' = (mu_i - j lambda) q + beta_i, so its
    offset from the steady state beta_i / (j lambda - mu_i) decays by exp((mu_i - j lambda) dt) and jumps by
    the change of that steady state at each change of lambda. Amplitudes relative to |H(j ratio[-1])|, the
    worst over the excitation phase (a conjugate pair's two terms added)."""
    w1 = float(check_positive("natural_frequency_rad_s", natural_frequency_rad_s))
    r = np.asarray(ratio, dtype=float)
    if r.size < 1 or np.any(r <= 0):
        raise ValueError("ratio must hold at least one positive value")
    tau = (np.asarray(t_s, dtype=float) - float(t_s[-1])) * w1  # dimensionless time, 0 at the end
    a, b, c = _state_space(num, den)
    mu, vectors = np.linalg.eig(a)
    beta = np.linalg.solve(vectors, b.astype(complex))
    steady = beta[None, :] / (1j * r[:, None] - mu[None, :])  # per sample, per mode
    jumps = steady[:-1] - steady[1:]  # offset added at each change of lambda (at tau[1:])
    theta = np.concatenate([[0.0], np.cumsum(r[1:] * np.diff(tau))])  # rotation since tau[0]
    rotation = theta[-1] - theta[1:]  # still to turn after each change
    decay = np.exp(mu[None, :] * (-tau[1:, None]) - 1j * rotation[:, None])
    offset = np.sum(jumps * decay, axis=0)  # per mode, at the end
    terms = np.abs((c @ vectors) * offset)
    forced = abs(complex(c @ (vectors @ steady[-1])))
    keep = mu.imag >= -1e-12 * np.abs(mu)
    amplitude = (
        np.array(
            [
                terms[i] + terms[np.argmin(np.abs(mu - np.conj(mu[i])))] * (abs(mu[i].imag) > 0)
                for i in range(mu.size)
            ]
        )
        / forced
    )
    order = np.argsort(-mu[keep].real)
    return FreeResponse(mu[keep][order] * w1, amplitude[keep][order])


def window_bias_factor(decay_rate_per_s: float, window_s: float) -> float:
    """Mean of exp(-r t) over a window of length ``window_s`` [s] (1 for an empty window)."""
    x = decay_rate_per_s * window_s
    return 1.0 if x <= 1e-12 else float(-math.expm1(-x) / x)


def leftover_bias(free: FreeResponse, elapsed_s: float, window_s: float) -> float:
    """Upper bound of the relative bias a sine fit over [elapsed, elapsed + window] after the step takes
    from the leftover free response: sum of each mode's envelope averaged over the window."""
    return _bias_at(free, window_s)(elapsed_s)


def settle_time_s(free: FreeResponse, tolerance_rel: float, window_s: float = 0.0) -> float:
    """Shortest time after the step [s] from which a window of ``window_s`` sees a leftover-transient bias
    of at most ``tolerance_rel`` (relative); inf if a mode does not decay."""
    tol = float(check_positive("tolerance_rel", tolerance_rel))
    if np.any(free.poles_rad_s.real >= 0.0) and np.any(free.amplitude_rel > 0.0):
        return math.inf
    bias = _bias_at(free, window_s)
    if bias(0.0) <= tol:
        return 0.0
    hi = 1.0
    while bias(hi) > tol:
        hi *= 2.0
    lo = 0.0
    for _ in range(50):  # bisection to ~1e-15 of hi
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if bias(mid) > tol else (lo, mid)
    return hi


def _bias_at(free: FreeResponse, window_s: float) -> Callable[[float], float]:
    """:func:`leftover_bias` of ``free`` over ``window_s`` as a function of the elapsed time, with each
    mode's amplitude, rate and window factor worked out once (the same sum, term by term, as it)."""
    modes = [
        (float(amp), -float(pole.real), window_bias_factor(-float(pole.real), window_s))
        for pole, amp in zip(free.poles_rad_s, free.amplitude_rel, strict=True)
    ]

    def bias(elapsed_s: float) -> float:
        elapsed = max(elapsed_s, 0.0)
        total = 0.0
        for amp, rate, factor in modes:
            total += amp * math.exp(-rate * elapsed) * factor
        return total

    return bias
