"""Tune the damper on the identified rig (pure, no ROS).

From the identified geometry (estimation.identification.identified_geometry) predict Mt1(lambda) at every
reachable pressure, choose the pressure that minimises the peak (``hinf``) or Mt1 at lambda = 1 of the
identified rig's own natural frequency (``lambda1``), and express it in the terms the pressure controller
speaks: its ``target_zeta_a`` is inverted with the NOMINAL geometry, so the target that makes the controller
hold pressure p is the nominal zeta_a at p (``commanded_zeta_a``). The controller's published /damper/zeta_a
and /damper/k stay nominal; the identified values at p are in the plan.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from airdamper_rig.model import damper, frf, optima
from airdamper_rig.model.geometry import RigGeometry

CRITERIA = optima.CRITERIA
WINDOW_GUARD = 1e-9
"""Relative margin inside [pressure_min_pa, pressure_max_pa] so the controller's own inversion never lands
a rounding error outside its window."""


@dataclass(frozen=True)
class OperatingPrediction:
    """What the identified model predicts at one pressure."""

    pressure_pa: float
    k: float
    zeta_a: float
    peak_mt1: float
    peak_frequency_hz: float
    mt1_at_lambda1: float


@dataclass(frozen=True)
class TuningPlan:
    """The chosen pressure, the controller's nominal target that holds it, and the predictions."""

    criterion: str
    model: str
    pressure_min_pa: float
    pressure_max_pa: float
    chosen: OperatingPrediction
    start: OperatingPrediction
    commanded_zeta_a: float  # target_zeta_a (nominal terms) whose inversion is chosen.pressure_pa
    at_window_edge: bool

    def objective(self, prediction: OperatingPrediction) -> float:
        """The criterion's value: the peak (hinf) or Mt1 at lambda = 1 (lambda1)."""
        return prediction.peak_mt1 if self.criterion == "hinf" else prediction.mt1_at_lambda1

    def as_dict(self) -> dict[str, object]:
        return {
            "criterion": self.criterion,
            "model": self.model,
            "pressure_min_pa": self.pressure_min_pa,
            "pressure_max_pa": self.pressure_max_pa,
            "chosen": asdict(self.chosen),
            "start": asdict(self.start),
            "commanded_zeta_a": self.commanded_zeta_a,
            "at_window_edge": self.at_window_edge,
        }


def predict(geometry: RigGeometry, pressure_pa: float, model: str = "physical") -> OperatingPrediction:
    """k, zeta_a, the Mt1 peak (value, frequency) and Mt1 at lambda = 1 of a rig at an absolute pressure."""
    props = damper.damper_properties(geometry, pressure_pa)
    k, zeta_a = float(props.k), float(props.zeta_a)
    nt = geometry.tank_volume_ratio if model == "physical" else None
    peak, lam = optima.peak_transmissibility(
        k, zeta_a, geometry.system_damping_ratio, model=model, tank_volume_ratio=nt
    )
    at_one = float(np.abs(frf.frf_model(model, 1.0, k, zeta_a, geometry.system_damping_ratio, nt)))
    return OperatingPrediction(
        float(pressure_pa), k, zeta_a, peak, lam * geometry.natural_frequency_hz, at_one
    )


def predict_over_window(
    geometry: RigGeometry,
    pressure_min_pa: float,
    pressure_max_pa: float,
    model: str = "physical",
    count: int = 41,
) -> list[OperatingPrediction]:
    """Predictions at ``count`` log-spaced pressures across the reachable window (for the tune figure)."""
    pressures = np.geomspace(pressure_min_pa, pressure_max_pa, count)
    return [predict(geometry, float(p), model) for p in pressures]


def commanded_zeta_a(
    nominal: RigGeometry, pressure_pa: float, pressure_min_pa: float, pressure_max_pa: float
) -> float:
    """target_zeta_a in the controller's nominal terms whose inversion is ``pressure_pa`` (kept a hair
    inside the window so the controller's own inversion cannot round out of it)."""
    lo, hi = pressure_min_pa * (1.0 + WINDOW_GUARD), pressure_max_pa * (1.0 - WINDOW_GUARD)
    return float(damper.zeta_a_at_pressure(nominal, min(max(pressure_pa, lo), hi)))


def plan_tuning(
    identified: RigGeometry,
    nominal: RigGeometry,
    pressure_min_pa: float,
    pressure_max_pa: float,
    start_pressure_pa: float,
    *,
    criterion: str = "hinf",
    model: str = "physical",
) -> TuningPlan:
    """Choose the pressure in [pressure_min_pa, pressure_max_pa] that is best for the identified rig."""
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    best = optima.best_pressure(
        identified, pressure_min_pa, pressure_max_pa, criterion=criterion, model=model
    )
    command = commanded_zeta_a(nominal, best.pressure_pa, pressure_min_pa, pressure_max_pa)
    pressure = float(damper.pressure_for_zeta_a(nominal, command))
    return TuningPlan(
        criterion=criterion,
        model=model,
        pressure_min_pa=float(pressure_min_pa),
        pressure_max_pa=float(pressure_max_pa),
        chosen=predict(identified, pressure, model),
        start=predict(identified, start_pressure_pa, model),
        commanded_zeta_a=command,
        at_window_edge=best.at_window_edge,
    )


def verification_frequencies(
    plan: TuningPlan, count: int = 5, span: float = 0.08, max_frequency_hz: float = math.inf
) -> list[float]:
    """``count`` excitation frequencies [Hz] within +/- ``span`` (relative) of the predicted peak."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    centre = plan.chosen.peak_frequency_hz
    offsets = np.linspace(-span, span, count) if count > 1 else np.zeros(1)
    return [float(min(centre * (1.0 + o), max_frequency_hz)) for o in offsets]


@dataclass(frozen=True)
class MeasuredPeak:
    """The peak of measured points: the vertex of a parabola through the largest point and its neighbours,
    or the largest point itself when it lies at the edge of the measured band (``interior`` False)."""

    mt1: float
    frequency_hz: float
    largest_point_mt1: float
    largest_point_frequency_hz: float
    interior: bool


def measured_peak(frequency_hz: Sequence[float], mt1: Sequence[float]) -> MeasuredPeak:
    """Peak of a measured curve (points in any order; at least one)."""
    order = np.argsort(np.asarray(frequency_hz, dtype=float))
    f = np.asarray(frequency_hz, dtype=float)[order]
    m = np.asarray(mt1, dtype=float)[order]
    if f.size == 0:
        raise ValueError("no measured point")
    i = int(np.argmax(m))
    if i in (0, f.size - 1):
        return MeasuredPeak(float(m[i]), float(f[i]), float(m[i]), float(f[i]), False)
    a, b, c = np.polyfit(f[i - 1 : i + 2], m[i - 1 : i + 2], 2)
    vertex = -b / (2.0 * a)
    if not (a < 0.0 and f[i - 1] <= vertex <= f[i + 1]):
        return MeasuredPeak(float(m[i]), float(f[i]), float(m[i]), float(f[i]), True)
    return MeasuredPeak(float(np.polyval([a, b, c], vertex)), float(vertex), float(m[i]), float(f[i]), True)
