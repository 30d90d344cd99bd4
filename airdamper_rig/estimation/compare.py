"""Compare measured transmissibility curves (pure): `airdamper compare RUN RUN...`.

Each curve is compared with the first (the reference), on the reference's lambdas inside the other curve's
swept range. Where the lambdas differ the other curve is interpolated, not on Mt1 itself (a resonance is far
from linear between points 0.05 apart) but on its ratio to a smooth template: the theory at that curve's
measured operating point, its frequency axis fitted to the points. r = Mt1 / T(lambda) varies slowly, is
interpolated linearly, and Mt1 = r T; the interpolated value's std follows from the interpolation weights.
Each difference has its combined std (independent runs: the variances add) and a z score.

Quantities compared: Mt1 at each common lambda, the peak Mt1 and the lambda of the peak. The peak of a curve
is the maximum of its template-interpolated Mt1 over its swept range (a peak at the range's edge is not
resolved and not compared, nor one that every draw puts at the same lambda); its std comes from a Monte
Carlo over the points' stds (fixed seed).

A difference is significant when its |z| exceeds the Sidak threshold that keeps the family-wise false-alarm
rate of all the tests of one pair at ``FAMILY_ALPHA`` (1 %): 3.46 for 17 points and the two peak tests.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from statistics import NormalDist
from typing import Any

import numpy as np

from airdamper_rig.model.damper import damper_properties
from airdamper_rig.model.frf import frf_at_operating_point
from airdamper_rig.model.geometry import DEFAULT_GEOMETRY, RigGeometry

FAMILY_ALPHA = 0.01
"""False-alarm probability of one comparison (all its tests together) between two runs of the same rig."""
PEAK_DRAWS = 1000
"""Monte Carlo draws for the peak's std."""
GRID_POINTS = 2001  # over the swept range, for the peak
LOCAL_POINTS = 401  # around the peak, for its std
SCALE_RANGE = (0.8, 1.25)
"""Frequency scales of the template that fit_scale searches."""
COVER_SLACK_REL = 0.005
"""A lambda this close outside a curve's range still counts as inside it."""
EDGE_FRACTION = 0.002
"""A peak within this fraction of the swept range from its edge is not resolved."""


@dataclass(frozen=True)
class Curve:
    """One measured curve (sorted by lambda) with the template used to interpolate it."""

    label: str
    lam: np.ndarray
    mt1: np.ndarray
    mt1_std: np.ndarray
    k: float = math.nan
    zeta_a: float = math.nan
    zeta1: float = DEFAULT_GEOMETRY.system_damping_ratio
    tank_volume_ratio: float = DEFAULT_GEOMETRY.tank_volume_ratio
    scale: float = 1.0  # the template's frequency scale fitted to the points (fit_scale)

    @classmethod
    def from_rows(
        cls, label: str, rows: Sequence[Mapping[str, float]], geometry: RigGeometry = DEFAULT_GEOMETRY
    ) -> Curve:
        """From curve.csv rows: the usable ones (finite lambda, mt1 > 0, mt1_std > 0); ValueError if < 2."""
        kept = sorted(
            (float(r["lambda"]), float(r["mt1"]), float(r["mt1_std"]))
            for r in rows
            if all(math.isfinite(float(r.get(c, math.nan))) for c in ("lambda", "mt1", "mt1_std"))
            and float(r["mt1"]) > 0
            and float(r["mt1_std"]) > 0
        )
        if len(kept) < 2:
            raise ValueError(f"{label}: fewer than two usable points (lambda, mt1, mt1_std > 0)")
        lam, mt1, std = (np.array(c) for c in zip(*kept, strict=True))
        k, zeta_a = _operating_point(rows, geometry)
        curve = cls(
            label, lam, mt1, std, k, zeta_a, geometry.system_damping_ratio, geometry.tank_volume_ratio
        )
        return dataclasses.replace(curve, scale=curve.fit_scale())

    def template(self, lam: np.ndarray, scale: float | None = None) -> np.ndarray:
        """The smooth shape the interpolation works on: |theory| at the curve's operating point (without one:
        the rig without the damper, still a resonance), on the frequency axis stretched by ``scale``
        (default: the fitted one)."""
        usable = math.isfinite(self.k) and math.isfinite(self.zeta_a)
        known = usable and ((self.k > 0 and self.zeta_a > 0) or self.k == 0 == self.zeta_a)
        k, zeta_a = (self.k, self.zeta_a) if known else (0.0, 0.0)
        stretched = np.asarray(lam) / (self.scale if scale is None else scale)
        h = frf_at_operating_point(stretched, k, zeta_a, self.zeta1, self.tank_volume_ratio)
        return np.asarray(np.abs(h))

    def fit_scale(self) -> float:
        """The frequency scale that makes the template's shape closest to the points' (weighted least
        squares on log Mt1, a free level): a rig whose resonance moved keeps a nearly flat ratio."""
        w = (self.mt1 / self.mt1_std) ** 2

        def misfits(scales: np.ndarray) -> np.ndarray:
            log_ratio = np.log(self.mt1) - np.log(self.template(self.lam[None, :] / scales[:, None], 1.0))
            level = (log_ratio @ w) / np.sum(w)
            return np.asarray(((log_ratio - level[:, None]) ** 2) @ w)

        coarse = np.linspace(SCALE_RANGE[0], SCALE_RANGE[1], 181)
        best = coarse[int(np.argmin(misfits(coarse)))]
        step = coarse[1] - coarse[0]
        fine = np.linspace(best - step, best + step, 201)
        return float(fine[int(np.argmin(misfits(fine)))])

    def weights(self, lam: np.ndarray) -> np.ndarray:
        """Linear interpolation weights (len(lam) x points) of r = mt1 / template; lam inside the range."""
        j = np.clip(np.searchsorted(self.lam, lam, side="right") - 1, 0, self.lam.size - 2)
        t = (lam - self.lam[j]) / (self.lam[j + 1] - self.lam[j])
        w = np.zeros((lam.size, self.lam.size))
        rows = np.arange(lam.size)
        w[rows, j], w[rows, j + 1] = 1.0 - t, t
        return w

    def at(self, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated Mt1 and its std at ``lam`` (inside the swept range)."""
        w = self.weights(lam)
        t_points, t_here = self.template(self.lam), self.template(lam)
        value = (w @ (self.mt1 / t_points)) * t_here
        std = np.sqrt((w**2) @ ((self.mt1_std / t_points) ** 2)) * t_here
        return value, std

    def covers(self, lam: np.ndarray) -> np.ndarray:
        """Which of ``lam`` lie inside the swept range, give or take COVER_SLACK_REL (two sweeps of the same
        lambdas realise them a little differently; the ratio extrapolates that far linearly)."""
        low, high = self.lam[0] * (1 - COVER_SLACK_REL), self.lam[-1] * (1 + COVER_SLACK_REL)
        return np.asarray((lam >= low) & (lam <= high))


def _median(rows: Sequence[Mapping[str, float]], column: str) -> float:
    values = [float(r.get(column, math.nan)) for r in rows]
    finite = [v for v in values if math.isfinite(v)]
    return float(np.median(finite)) if finite else math.nan


def _operating_point(rows: Sequence[Mapping[str, float]], geometry: RigGeometry) -> tuple[float, float]:
    """Median (k, zeta_a) of the rows; from the median pressure when the rows have none; NaN if neither."""
    k, zeta_a = _median(rows, "k"), _median(rows, "zeta_a")
    pressure = _median(rows, "pressure_pa")
    if not (math.isfinite(k) and math.isfinite(zeta_a)) and math.isfinite(pressure) and pressure > 0:
        props = damper_properties(geometry, pressure)
        return float(props.k), float(props.zeta_a)
    return k, zeta_a


@dataclass(frozen=True)
class Peak:
    """A curve's peak: Mt1 and lambda with their stds; ``resolved`` False when it lies at the range's edge."""

    mt1: float
    mt1_std: float
    lam: float
    lam_std: float
    resolved: bool


def peak_of(curve: Curve, draws: int = PEAK_DRAWS, seed: int = 0) -> Peak:
    """The maximum of the template-interpolated curve over its swept range, std by Monte Carlo (drawn on a
    grid around the maximum, between the points on either side of it)."""
    t_points = curve.template(curve.lam)
    r = curve.mt1 / t_points

    def interpolated(grid: np.ndarray, ratios: np.ndarray) -> np.ndarray:
        return np.asarray((ratios @ curve.weights(grid).T) * curve.template(grid))

    grid = np.linspace(curve.lam[0], curve.lam[-1], GRID_POINTS)
    best = int(np.argmax(interpolated(grid, r)))
    margin = EDGE_FRACTION * (grid[-1] - grid[0])
    resolved = bool(grid[0] + margin < grid[best] < grid[-1] - margin)
    i = int(np.searchsorted(curve.lam, grid[best]))
    local = np.linspace(curve.lam[max(i - 2, 0)], curve.lam[min(i + 1, curve.lam.size - 1)], LOCAL_POINTS)
    noise = np.random.default_rng(seed).standard_normal((draws, curve.lam.size))
    drawn = interpolated(local, r + noise * curve.mt1_std / t_points)
    at = np.argmax(drawn, axis=1)
    value = interpolated(grid[best : best + 1], r)
    resolved = resolved and float(np.std(local[at])) > local[1] - local[0]  # a peak pinned to one lambda
    return Peak(
        float(value[0]),
        float(np.std(drawn[np.arange(draws), at])),
        float(grid[best]),
        float(np.std(local[at])),
        bool(resolved),
    )


@dataclass(frozen=True)
class Difference:
    """other - reference, with the combined std, z and whether |z| is above the pair's threshold."""

    quantity: str  # "mt1" (at lambda), "peak_mt1", "peak_lambda"
    lam: float
    reference: float
    other: float
    difference: float
    std: float
    z: float
    significant: bool

    @property
    def relative(self) -> float:
        return self.difference / self.reference


@dataclass(frozen=True)
class Comparison:
    """One curve against the reference: every difference, the threshold, chi2 of the point differences."""

    reference: str
    other: str
    threshold_z: float
    points: list[Difference]
    peaks: list[Difference]
    chi2: float
    reference_peak: Peak
    other_peak: Peak
    skipped_lambdas: list[float] = field(default_factory=list)  # outside the other curve's range

    @property
    def significant(self) -> list[Difference]:
        return [d for d in [*self.peaks, *self.points] if d.significant]

    def sentences(self) -> list[str]:
        """The significant differences in a sentence each (or one saying there is none)."""
        out = [_peak_sentence(d) for d in self.peaks if d.significant]
        shown = [d for d in self.points if d.significant]
        if shown:
            worst = max(shown, key=lambda d: abs(d.z))
            out.append(
                f"Mt1 differs at {len(shown)} of {len(self.points)} lambdas: largest "
                f"{100 * worst.relative:+.2f} % at lambda {worst.lam:.3f}, z = {worst.z:.1f}"
            )
        if not out:
            tests = [*self.peaks, *self.points]
            largest = max((abs(d.z) for d in tests), default=0.0)
            out.append(
                f"no significant difference (largest |z| = {largest:.1f} of {len(tests)} tests; "
                f"threshold {self.threshold_z:.2f} for {100 * FAMILY_ALPHA:g} % family-wise)"
            )
        return out

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["sentences"] = self.sentences()
        d["significant_count"] = len(self.significant)
        return d


def _peak_sentence(d: Difference) -> str:
    if d.quantity == "peak_mt1":
        word = "lower" if d.difference < 0 else "higher"
        return (
            f"peak {abs(100 * d.relative):.2g} % {word} ({d.reference:.4f} -> {d.other:.4f}), z = {d.z:.1f}"
        )
    return f"peak at lambda {d.reference:.4f} -> {d.other:.4f} ({100 * d.relative:+.2g} %), z = {d.z:.1f}"


def sidak_threshold(tests: int, family_alpha: float = FAMILY_ALPHA) -> float:
    """|z| above which one of ``tests`` two-sided tests is significant at family-wise ``family_alpha``."""
    per_test = 1.0 - (1.0 - family_alpha) ** (1.0 / max(tests, 1))
    return NormalDist().inv_cdf(1.0 - per_test / 2.0)


def compare(reference: Curve, other: Curve) -> Comparison:
    """``other`` against ``reference`` (module docstring)."""
    inside = other.covers(reference.lam)
    lam = reference.lam[inside]
    value, std = other.at(lam)
    ref_value, ref_std = reference.mt1[inside], reference.mt1_std[inside]
    p_ref, p_other = peak_of(reference), peak_of(other, seed=1)
    peak_pairs = []
    if p_ref.resolved and p_other.resolved:
        peak_pairs = [
            ("peak_mt1", p_ref.lam, p_ref.mt1, p_ref.mt1_std, p_other.mt1, p_other.mt1_std),
            ("peak_lambda", p_ref.lam, p_ref.lam, p_ref.lam_std, p_other.lam, p_other.lam_std),
        ]
    threshold = sidak_threshold(lam.size + len(peak_pairs))
    points = [
        _difference("mt1", float(x), float(a), float(sa), float(b), float(sb), threshold)
        for x, a, sa, b, sb in zip(lam, ref_value, ref_std, value, std, strict=True)
    ]
    peaks = [_difference(q, x, a, sa, b, sb, threshold) for q, x, a, sa, b, sb in peak_pairs]
    return Comparison(
        reference.label, other.label, threshold, points, peaks,
        float(sum(d.z**2 for d in points)), p_ref, p_other,
        [float(x) for x in reference.lam[~inside]],
    )  # fmt: skip


def _difference(
    quantity: str, lam: float, ref: float, ref_std: float, other: float, other_std: float, threshold: float
) -> Difference:
    std = math.hypot(ref_std, other_std)
    z = (other - ref) / std if std > 0 else math.copysign(math.inf, other - ref) if other != ref else 0.0
    return Difference(quantity, lam, ref, other, other - ref, std, z, abs(z) > threshold)


def compare_all(curves: Sequence[Curve]) -> list[Comparison]:
    """Each curve after the first against the first."""
    if len(curves) < 2:
        raise ValueError("compare needs at least two curves")
    return [compare(curves[0], other) for other in curves[1:]]
