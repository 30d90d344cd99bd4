"""Host-side calibration, guided (no ROS): LVDT cores at gauge-block positions, the transducer vented and on
a reference; a straight line through the averaged raw counts, its uncertainty, a linearity check, and the
calibration file the nodes load as a params file.

An LVDT: x [m] = meters_per_count * counts + offset_m, from two or more known positions (a further one
checks linearity). The transducer: p [Pa abs] = pa_per_count * counts - zero_pa, from the vented tank
(atmospheric: the barometer's value) and one or more reference-gauge points. Each point averages about a
second of samples; its standard error comes from batch means (the samples are correlated by the
conditioner's bandwidth). The line is a weighted least-squares fit of counts on the (exact) references,
inverted; its covariance is scaled by chi2/dof when that exceeds 1. A point off the line by more than the
tolerance (plus 4 std of the line there) is refused with one line, and nothing is written.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from airdamper_rig.commissioning.session import BoardSession
from airdamper_rig.devices.calibration import LvdtCalibration, PressureCalibration
from airdamper_rig.devices.link import board_idn
from airdamper_rig.devices.protocol import SetValve, Stop

AVERAGE_S = 1.0  # device seconds averaged per point
SETTLE_S = 0.3  # device seconds let pass after the operator said a point is set
BATCHES = 10  # batch means for a point's standard error
MIN_SEM_COUNTS = 0.05  # floor of a point's standard error: a quiet ADC does not average below its steps
CHECK_SIGMAS = 4.0
LVDT_LINEARITY_M = 5e-5  # 0.1 % of the 50 mm span: above a 0.25 % FS LVDT's residuals over +/-20 mm
PRESSURE_LINEARITY_PA = 1500.0  # 0.15 % of the 1 MPa span
VENT_STEADY_PA_PER_S = 100.0  # vented: the 1 s means change by less than this per second
VENT_MAX_S = 60.0


class CalibrationError(ValueError):
    """A calibration that cannot be trusted (a point off the line, too few points): one line."""


class Operator(Protocol):
    """What the procedures ask of the person (or the sim) at the rig (cli/rig_access.py)."""

    def say(self, text: str) -> None: ...
    def set_lvdt(self, node: str, position_m: float) -> float: ...
    def release_lvdt(self, node: str) -> None: ...
    def vent_to_atmosphere(self, barometer_pa: float) -> float: ...
    def set_reference_pressure(self, pressure_pa: float) -> float: ...
    def release_reference(self) -> None: ...


@dataclass(frozen=True)
class Point:
    """One calibration point: the reference (position [m] or pressure [Pa]) and the averaged counts."""

    reference: float
    counts_mean: float
    counts_std: float
    counts_sem: float  # standard error of the mean (batch means)
    samples: int


def point_from_counts(reference: float, counts: Sequence[int], batches: int = BATCHES) -> Point:
    """Average ``counts`` (at least ``batches`` samples) into a Point; the standard error from batch means."""
    c = np.asarray(counts, dtype=float)
    if c.size < batches:
        raise CalibrationError(f"only {c.size} samples at {reference:g}: the board is not streaming")
    means = np.array([b.mean() for b in np.array_split(c, batches)])
    sem = max(float(means.std(ddof=1)) / math.sqrt(batches), MIN_SEM_COUNTS)
    return Point(float(reference), float(c.mean()), float(c.std()), sem, int(c.size))


@dataclass(frozen=True)
class Line:
    """reference = gain * counts + intercept, with the covariance of (gain, intercept)."""

    gain: float
    intercept: float
    covariance: np.ndarray  # 2 x 2, (gain, intercept)
    chi2: float
    dof: int

    @property
    def gain_std(self) -> float:
        return math.sqrt(float(self.covariance[0, 0]))

    @property
    def intercept_std(self) -> float:
        return math.sqrt(float(self.covariance[1, 1]))

    def value(self, counts: float) -> float:
        return self.gain * counts + self.intercept

    def value_std(self, counts: float) -> float:
        g = np.array([counts, 1.0])
        return math.sqrt(max(float(g @ self.covariance @ g), 0.0))

    def counts_at(self, reference: float) -> float:
        return (reference - self.intercept) / self.gain


def fit_line(points: Sequence[Point]) -> Line:
    """The weighted least-squares line counts = a + b * reference (errors in the counts: the references
    are exact), returned inverted as reference = gain * counts + intercept with the delta-method
    covariance, scaled by chi2/dof when above 1."""
    refs = [p.reference for p in points]
    if len(points) < 2 or len(set(refs)) < 2:
        raise CalibrationError(f"a line needs two distinct reference points, got {len(set(refs))}")
    x = np.array(refs)
    y = np.array([p.counts_mean for p in points])
    w = 1.0 / np.array([p.counts_sem for p in points]) ** 2
    design = np.column_stack([np.ones_like(x), x])
    normal = design.T @ (design * w[:, None])
    a, b = np.linalg.solve(normal, design.T @ (w * y))
    cov_ab = np.linalg.inv(normal)
    residuals = y - (a + b * x)
    chi2, dof = float(np.sum(w * residuals**2)), len(points) - 2
    if dof > 0 and chi2 / dof > 1.0:
        cov_ab = cov_ab * (chi2 / dof)
    gain, intercept = 1.0 / b, -a / b
    jacobian = np.array([[0.0, -1.0 / b**2], [-1.0 / b, a / b**2]])  # d(gain, intercept) / d(a, b)
    return Line(float(gain), float(intercept), jacobian @ cov_ab @ jacobian.T, chi2, dof)


@dataclass(frozen=True)
class Residual:
    """A point's distance from the line [reference units] and what is allowed there."""

    point: Point
    residual: float  # given reference - the line's value at its counts
    allowed: float
    fitted: bool  # a point of the fit (else the check point)

    @property
    def ok(self) -> bool:
        return abs(self.residual) <= self.allowed


def residuals(
    line: Line, fitted: Sequence[Point], checks: Sequence[Point], tolerance: float
) -> list[Residual]:
    """Every point's residual; allowed = ``tolerance`` + CHECK_SIGMAS std of (line + the point's mean)."""
    out = []
    for point, is_fit in [*((p, True) for p in fitted), *((p, False) for p in checks)]:
        spread = math.hypot(line.value_std(point.counts_mean), abs(line.gain) * point.counts_sem)
        out.append(
            Residual(
                point,
                point.reference - line.value(point.counts_mean),
                tolerance + CHECK_SIGMAS * spread,
                is_fit,
            )
        )
    return out


@dataclass(frozen=True)
class CalibrationResult:
    """A finished calibration of one node: the line, its points and residuals, and the board's identity."""

    node: str
    kind: str  # "lvdt" | "pressure"
    line: Line
    residuals: list[Residual]
    date: str
    board: str  # IDN: kind,name,firmware
    port: str
    barometer_pa: float = math.nan

    @property
    def checked(self) -> bool:
        """Whether linearity was checked at all (a point beyond the two a line needs)."""
        return len(self.residuals) > 2

    def parameters(self) -> dict[str, Any]:
        """The node's calibration parameters and the record (``calibration.*``) for the calibration file."""
        line = self.line
        if self.kind == "lvdt":
            calibration: dict[str, Any] = {"meters_per_count": line.gain, "offset_m": line.intercept}
            LvdtCalibration(line.gain, line.intercept)  # raises for a line the node would refuse
            unit = "m"
        else:
            calibration = {"pa_per_count": line.gain, "zero_pa": -line.intercept}
            PressureCalibration(line.gain, -line.intercept)
            unit = "pa"
        points = [r.point for r in self.residuals]
        record: dict[str, Any] = {
            "date": self.date,
            "board": self.board,
            "port": self.port,
            f"reference_{unit}": [p.reference for p in points],
            "counts_mean": [p.counts_mean for p in points],
            "counts_std": [p.counts_std for p in points],
            "counts_sem": [p.counts_sem for p in points],
            "samples": [p.samples for p in points],
            "fitted": [r.fitted for r in self.residuals],
            f"residual_{unit}": [r.residual for r in self.residuals],
            f"allowed_{unit}": [r.allowed for r in self.residuals],
            "gain_std": line.gain_std,
            "intercept_std": line.intercept_std,
            "gain_intercept_correlation": float(line.covariance[0, 1] / (line.gain_std * line.intercept_std)),
            "chi2": line.chi2,
            "dof": line.dof,
        }
        if math.isfinite(self.barometer_pa):
            record["barometer_pa"] = self.barometer_pa
        return {**calibration, "calibration": record}

    def summary(self) -> str:
        line = self.line
        if self.kind == "lvdt":
            head = (
                f"{self.node}: meters_per_count = {line.gain:.7g} +/- {line.gain_std:.2g} "
                f"({100 * line.gain_std / line.gain:.3f} %), offset_m = {1e3 * line.intercept:.4f} "
                f"+/- {1e3 * line.intercept_std:.4f} mm"
            )
            scale, unit = 1e3, "mm"
        else:
            head = (
                f"{self.node}: pa_per_count = {line.gain:.6g} +/- {line.gain_std:.2g} "
                f"({100 * line.gain_std / line.gain:.3f} %), zero_pa = {-line.intercept:.6g} "
                f"+/- {line.intercept_std:.3g} Pa"
            )
            scale, unit = 1e-3, "kPa"
        lines = [head]
        for r in self.residuals:
            tag = "fit" if r.fitted else "check"
            lines.append(
                f"  {tag:5} {scale * r.point.reference:10.4f} {unit}: counts {r.point.counts_mean:9.3f} "
                f"(std {r.point.counts_std:.2f}, {r.point.samples} samples), residual "
                f"{scale * r.residual:+.4f} {unit} (allowed {scale * r.allowed:.4f})"
            )
        if not self.checked:
            lines.append("  linearity not checked: give a further point to check it")
        return "\n".join(lines)


def checked_result(result: CalibrationResult) -> CalibrationResult:
    """``result`` if every point lies on the line within what is allowed; else CalibrationError (worst)."""
    bad = [r for r in result.residuals if not r.ok]
    if not bad:
        return result
    worst = max(bad, key=lambda r: abs(r.residual) / r.allowed)
    scale, unit = (1e3, "mm") if result.kind == "lvdt" else (1e-3, "kPa")
    at, off, allowed = (scale * v for v in (worst.point.reference, abs(worst.residual), worst.allowed))
    raise CalibrationError(
        f"{result.node}: the point at {at:.4g} {unit} is {off:.4g} {unit} off the line through the others "
        f"(allowed {allowed:.3g} {unit}): a mistyped or misplaced reference? Nothing written; measure again"
    )


# ---- the procedures ------------------------------------------------------------------------------------
def measure_point(session: BoardSession, node: str, reference: float, timeout_s: float) -> Point:
    session.wait_device_time(node, SETTLE_S, timeout_s)
    counts = [int(s.counts) for s in session.collect(node, AVERAGE_S, timeout_s)]  # type: ignore[union-attr]
    return point_from_counts(reference, counts)


def calibrate_lvdt(
    session: BoardSession,
    node: str,
    operator: Operator,
    positions_m: Sequence[float],
    check_m: Sequence[float],
    *,
    date: str,
    tolerance_m: float = LVDT_LINEARITY_M,
    timeout_s: float = 30.0,
) -> CalibrationResult:
    """The core of ``node`` at each position (then each check position), about a second averaged at each,
    a line through the first ones, checked on all."""
    points: list[Point] = []
    try:
        for x in [*positions_m, *check_m]:
            given = operator.set_lvdt(node, x)
            point = measure_point(session, node, given, timeout_s)
            operator.say(
                f"  {1e3 * given:8.3f} mm: counts {point.counts_mean:9.3f} mean, {point.counts_std:.2f} std "
                f"({point.samples} samples)"
            )
            points.append(point)
    finally:
        operator.release_lvdt(node)
    fitted, checks = points[: len(positions_m)], points[len(positions_m) :]
    line = fit_line(fitted)
    return checked_result(
        CalibrationResult(
            node, "lvdt", line, residuals(line, fitted, checks, tolerance_m), date, *_board(session, node)
        )
    )


def calibrate_pressure(
    session: BoardSession,
    operator: Operator,
    barometer_pa: float,
    references_pa: Sequence[float],
    *,
    date: str,
    node: str = "pressure_controller",
    tolerance_pa: float = PRESSURE_LINEARITY_PA,
    timeout_s: float = 60.0,
) -> CalibrationResult:
    """Vented (atmospheric: the barometer's value) and each reference pressure; a line through all of them,
    each point checked against the others when there are three or more."""
    points: list[Point] = []
    try:
        session.command(node, SetValve(-1.0))
        wait_vented(session, node, timeout_s)
        atmosphere = operator.vent_to_atmosphere(barometer_pa)
        points.append(measure_point(session, node, atmosphere, timeout_s))
        session.command(node, Stop())
        operator.say(f"  vented {atmosphere / 1e3:9.3f} kPa: counts {points[-1].counts_mean:8.3f}")
        for pressure in references_pa:
            given = operator.set_reference_pressure(pressure)
            points.append(measure_point(session, node, given, timeout_s))
            operator.say(f"  {given / 1e3:15.3f} kPa: counts {points[-1].counts_mean:8.3f}")
    finally:
        session.command(node, Stop())
        operator.release_reference()
    line = fit_line(points)
    checks = (
        residuals(line, points, [], tolerance_pa)
        if len(points) > 2
        else residuals(line, points, [], math.inf)
    )
    return checked_result(
        CalibrationResult(
            node, "pressure", line, checks, date, *_board(session, node), barometer_pa=atmosphere
        )
    )


def wait_vented(
    session: BoardSession, node: str, timeout_s: float, transfer: PressureCalibration | None = None
) -> float:
    """Vent until the pressure stops falling (its 1 s means change by less than VENT_STEADY_PA_PER_S, in
    the transfer given or the datasheet's); returns the last mean in counts. At most VENT_MAX_S of device
    time."""
    transfer = transfer or PressureCalibration()
    previous: float | None = None
    waited = 0.0
    while True:
        counts = float(np.mean([s.counts for s in session.collect(node, 1.0, timeout_s)]))  # type: ignore[union-attr]
        waited += 1.0
        if previous is not None and abs(counts - previous) * transfer.pa_per_count < VENT_STEADY_PA_PER_S:
            return counts
        if waited >= VENT_MAX_S:
            raise CalibrationError(f"{node}: the pressure still falls after {VENT_MAX_S:g} s of venting")
        previous = counts


def _board(session: BoardSession, node: str) -> tuple[str, str]:
    """(IDN text, port) of the board a node's session streams."""
    identity = session.identity(node)
    return board_idn(identity) if identity is not None else "", session.stats(node).port


def merge_calibration(document: Mapping[str, Any], result: CalibrationResult) -> dict[str, Any]:
    """A calibration file's document with ``result``'s node section replaced (the others kept)."""
    merged = {str(k): v for k, v in document.items()}
    merged[result.node] = {"ros__parameters": result.parameters()}
    return merged


def load_document(text: str, where: str, parse: Callable[[str], Any]) -> dict[str, Any]:
    """A params file's document (empty text: {}); CalibrationError when it is not a mapping of nodes."""
    doc = parse(text) if text.strip() else {}
    if not isinstance(doc, dict) or not all(isinstance(v, dict) for v in doc.values()):
        raise CalibrationError(f"{where} is not a params file (node: {{ros__parameters: ...}}): not touched")
    return doc
