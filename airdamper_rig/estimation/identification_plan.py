"""Plan identification sweeps that find the rig (pure, no ROS): where is the response, at which pressures does
the resonance lie inside the cam's range, and which frequencies to measure there.

A rig that differs from its drawings may resonate outside the nominal sweep range at the starting pressure
(a stiffer spring with a narrower capillary: above the cam's limit at 2 bar). So `airdamper tune` without
``--lambda`` / ``--identify-pa`` first takes a **coarse scan** at the starting pressure: COARSE_POINTS
log-spaced frequencies from half the nominal natural frequency up to the cam's limit, at the estimator's
fast default precision. A curve without a peak still carries information (its flank fixes f1, zeta_a and
k through the model, with honest intervals: docs/identification.md), so a **preliminary fit** of every scan
so far predicts the resonance at each pressure of the valve's window. The **identification pressures** are
the one nearest the start whose predicted resonance lies inside the cam's range with a margin, and a second
about SECOND_PRESSURE_RATIO away (a joint fit frees k), inside the range too when one is. Each sweep's
**frequencies** follow its resonance: the default 17-point lambda shape, scaled so its dense part sits at
the predicted peak, clipped to the cam's range. When no reachable pressure is predicted inside the range,
the window's ends are scanned first; when they too show none, the rig cannot be identified here, and
:class:`UnidentifiableRigError` says why in one line.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from airdamper_rig.estimation.identification import (
    JOINT_PRESSURE_RATIO,
    IdentificationError,
    MeasuredCurve,
    peak_frequency_hz,
)
from airdamper_rig.model.geometry import RigGeometry

COARSE_POINTS = 8
COARSE_LOW_RATIO = 0.5  # the coarse scan starts at this fraction of the nominal natural frequency
RANGE_MARGIN = 1.15  # a resonance counts as inside when it lies this factor inside the range's ends
SECOND_PRESSURE_RATIO = 1.75  # the second identification pressure, from the first (2 -> 3.5 bar)
PRESSURE_GRID = 61  # pressures of the window where the resonance is predicted
BAND_SHAPE = (0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 1.3, 1.4, 1.6, 1.8, 2.0)
BAND_PEAK = 1.1  # where BAND_SHAPE's resonance sits (the default sweep's lambdas, nominal rig: 1.1)
MIN_STEP_REL = 0.015  # frequencies closer than this (relative) are one: the sweep matches points at 2 %


class UnidentifiableRigError(IdentificationError):
    """No reachable pressure puts the rig's resonance inside the cam's range: one line, saying why."""


@dataclass(frozen=True)
class Scan:
    """Where one measured curve's response is: its peak inside the band, or the band's edge it rises to."""

    pressure_pa: float
    where: str  # "inside" | "above" | "below"
    frequency_hz: float  # the peak (parabola vertex), or the edge the curve rises to


def coarse_frequencies(low_hz: float, high_hz: float, count: int = COARSE_POINTS) -> list[float]:
    """``count`` log-spaced frequencies [Hz] from ``low_hz`` to ``high_hz``."""
    if not 0.0 < low_hz < high_hz:
        raise ValueError(f"the scan needs 0 < low < high, got {low_hz}, {high_hz}")
    return [float(f) for f in np.geomspace(low_hz, high_hz, count)]


def locate_response(curve: MeasuredCurve) -> Scan:
    """Where a measured curve's Mt1 peaks: inside (the vertex of a parabola in log frequency through the
    largest point and its neighbours), or above / below the measured band."""
    f, m = curve.frequency_hz, curve.mt1
    i = int(np.argmax(m))
    if i == f.size - 1:
        return Scan(curve.operating_pressure_pa, "above", float(f[-1]))
    if i == 0:
        return Scan(curve.operating_pressure_pa, "below", float(f[0]))
    x = np.log(f[i - 1 : i + 2])
    a, b, _ = np.polyfit(x, m[i - 1 : i + 2], 2)
    vertex = -b / (2.0 * a) if a < 0 else x[1]
    return Scan(curve.operating_pressure_pa, "inside", float(np.exp(np.clip(vertex, x[0], x[2]))))


@dataclass(frozen=True)
class SweepPlan:
    """One identification sweep: its pressure, frequencies and the resonance expected there."""

    pressure_pa: float
    frequencies_hz: tuple[float, ...]
    predicted_peak_hz: float
    inside: bool  # the predicted resonance lies inside the cam's range


@dataclass(frozen=True)
class NextScan:
    """Scan the rig at this pressure first: the prediction is not trusted enough to plan without it."""

    pressure_pa: float
    reason: str


def band_frequencies(peak_hz: float, low_hz: float, high_hz: float) -> list[float]:
    """The default sweep's lambda shape scaled so its resonance sits at ``peak_hz`` [Hz], the points outside
    [low_hz, high_hz] dropped; a resonance outside the range gives points log-spaced over all of it."""
    wanted = [lam / BAND_PEAK * peak_hz for lam in BAND_SHAPE]
    kept = [f for f in wanted if low_hz <= f <= high_hz]
    if not low_hz * RANGE_MARGIN <= peak_hz <= high_hz / RANGE_MARGIN or len(kept) < len(BAND_SHAPE) // 2:
        kept = [float(f) for f in np.geomspace(low_hz, high_hz, len(BAND_SHAPE))]
    return _distinct(kept)


def _distinct(frequencies: Sequence[float]) -> list[float]:
    out: list[float] = []
    for f in sorted(frequencies):
        if not out or f > out[-1] * (1.0 + MIN_STEP_REL):
            out.append(f)
    return out


def plan_identification(
    identified: RigGeometry,
    window_pa: tuple[float, float],
    range_hz: tuple[float, float],
    start_pa: float,
    scans: Sequence[Scan],
    *,
    model: str = "physical",
) -> list[SweepPlan] | NextScan:
    """The identification sweeps for a rig the preliminary fit calls ``identified`` (from ``scans``), or the
    pressure to scan first, or UnidentifiableRigError. See the module docstring."""
    low_hz, high_hz = range_hz
    pressures = np.geomspace(window_pa[0], window_pa[1], PRESSURE_GRID)
    peaks = np.array([predicted_peak_hz(identified, float(p), scans, model) for p in pressures])
    inside = (peaks >= low_hz * RANGE_MARGIN) & (peaks <= high_hz / RANGE_MARGIN)
    if not inside.any():
        return _scan_an_end_or_give_up(window_pa, range_hz, scans, peaks)
    distance = np.abs(np.log(pressures / start_pa))
    first = float(pressures[inside][np.argmin(distance[inside])])
    second = _second_pressure(first, pressures, inside)
    plans = []
    for p in [first] + ([second] if second is not None else []):
        peak = predicted_peak_hz(identified, p, scans, model)
        is_inside = low_hz * RANGE_MARGIN <= peak <= high_hz / RANGE_MARGIN
        plans.append(SweepPlan(p, tuple(band_frequencies(peak, low_hz, high_hz)), peak, is_inside))
    return plans


def predicted_peak_hz(
    identified: RigGeometry, pressure_pa: float, scans: Sequence[Scan], model: str
) -> float:
    """The resonance at ``pressure_pa``: measured when a scan at that pressure found it inside its band,
    else the preliminary model's."""
    for scan in scans:
        if scan.where == "inside" and math.isclose(scan.pressure_pa, pressure_pa, rel_tol=0.02):
            return scan.frequency_hz
    return peak_frequency_hz(identified, pressure_pa, model)


def _second_pressure(first: float, pressures: np.ndarray, inside: np.ndarray) -> float | None:
    """A second pressure about SECOND_PRESSURE_RATIO from ``first`` (at least JOINT_PRESSURE_RATIO), inside
    the range when one such is; None when the window holds none that far."""
    ratio = np.exp(np.abs(np.log(pressures / first)))
    far = ratio >= JOINT_PRESSURE_RATIO * (1.0 + 1e-9)
    if not far.any():
        return None
    pool = far & inside if (far & inside).any() else far
    closeness = np.abs(np.log(ratio / SECOND_PRESSURE_RATIO))
    return float(pressures[pool][np.argmin(closeness[pool])])


def _log_distance(pressure_pa: float, others: Sequence[float]) -> float:
    return min((abs(math.log(pressure_pa / o)) for o in others), default=0.0)


def _scan_an_end_or_give_up(
    window_pa: tuple[float, float], range_hz: tuple[float, float], scans: Sequence[Scan], peaks: np.ndarray
) -> NextScan:
    scanned = [s.pressure_pa for s in scans]
    for end in sorted(window_pa, key=lambda p: _log_distance(p, scanned), reverse=True):  # farthest first
        if not any(math.isclose(end, s, rel_tol=0.02) for s in scanned):
            return NextScan(end, "the preliminary fit puts the resonance outside the cam's range everywhere")
    low, high = range_hz
    above = [s for s in scans if s.where == "above"]
    side = "above" if len(above) * 2 >= len(scans) else "below"
    edge = high if side == "above" else low
    scanned_kpa = ", ".join(f"{s.pressure_pa / 1e3:.4g}" for s in scans)
    raise UnidentifiableRigError(
        f"the rig cannot be identified within the cam's range ({low:.3g}-{high:.3g} Hz) and the valve's "
        f"window ({window_pa[0] / 1e3:.4g}-{window_pa[1] / 1e3:.4g} kPa): scans at {scanned_kpa} kPa all "
        f"rise to {edge:.3g} Hz and the fit puts its resonance at {min(peaks):.3g}-{max(peaks):.3g} Hz, "
        f"{side} the range at every reachable pressure"
        + (" (raise max_excitation_hz if the cam can go faster)" if side == "above" else "")
    )
