"""fit.png and tune.png (matplotlib, Agg): the identified model beside the measured curves.

fit.png: Mt1, phase and normalised residuals against excitation frequency: the data with 95 % error bars,
the fitted model and the nominal model at each curve's operating pressure.
tune.png: the predicted criterion over the reachable pressures (chosen and starting pressure marked), and the
measured curves at the start and at the chosen pressure against the identified model's prediction.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from airdamper_rig.estimation.identification import FitResult, MeasuredCurve, rig_frf
from airdamper_rig.estimation.sinefit import Z95
from airdamper_rig.model.frf import magnitude_and_phase_deg
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.tuning import OperatingPrediction, TuningPlan

DPI = 110


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _band(curves: Sequence[MeasuredCurve]) -> np.ndarray:
    lo = min(float(c.frequency_hz.min()) for c in curves)
    hi = max(float(c.frequency_hz.max()) for c in curves)
    return np.linspace(0.9 * lo, 1.05 * hi, 500)


def _data(ax_mag, ax_ph, curve: MeasuredCurve, color: str, label: str) -> None:
    ax_mag.errorbar(
        curve.frequency_hz, curve.mt1, yerr=Z95 * curve.mt1_std, fmt="o", ms=4, color=color, capsize=3,
        label=label,
    )  # fmt: skip
    ax_ph.errorbar(
        curve.frequency_hz, curve.phase_deg, yerr=Z95 * curve.phase_std_deg, fmt="o", ms=4, color=color,
        capsize=3,
    )  # fmt: skip


def _model(
    ax_mag, ax_ph, geometry: RigGeometry, pressure_pa: float, grid: np.ndarray, model: str, **style
) -> None:
    mag, phase = magnitude_and_phase_deg(rig_frf(geometry, grid, pressure_pa, model))
    ax_mag.plot(grid, mag, **style)
    style.pop("label", None)
    ax_ph.plot(grid, phase, **style)


def plot_fit(result: FitResult, path: Path, title: str = "") -> None:
    """Data (95 % error bars), fitted and nominal model per curve, and the residuals, to ``path``."""
    fig = _figure(8.5, 9.0)
    ax_mag, ax_ph, ax_res = fig.subplots(3, 1, sharex=True, height_ratios=[3, 2, 1.2])
    grid = _band([c.curve for c in result.curves])
    for i, fitted in enumerate(result.curves):
        color = f"C{i}"
        p = fitted.pressure_pa
        name = fitted.curve.label or f"curve {i + 1}"
        _data(ax_mag, ax_ph, fitted.curve, color, f"{name}: measured at {p:.4g} Pa (95 %)")
        _model(ax_mag, ax_ph, result.geometry, p, grid, result.model, color=color, label="identified model")
        _model(
            ax_mag, ax_ph, result.nominal_geometry, p, grid, result.model, color=color, ls=":", alpha=0.7,
            label="nominal model",
        )  # fmt: skip
        f = fitted.curve.frequency_hz
        ax_res.plot(f, fitted.mt1_residual, "o", ms=4, color=color)
        ax_res.plot(f, fitted.phase_residual, "s", ms=4, mfc="none", color=color)
    par = result.parameters
    summary = ", ".join(
        f"{label} = {par[name].value:.4g} +/- {par[name].std:.2g}"
        for name, label in (("natural_frequency_hz", "f1 [Hz]"), ("system_damping_ratio", "zeta1"),
                            ("k", "k"), ("zeta_a", "zeta_a"))
    )  # fmt: skip
    ax_mag.set_title((title or "Identified rig against the measured curve") + f"\n{summary}", fontsize=9)
    ax_mag.set_ylabel("Mt1 = |X1/U| [-]")
    ax_mag.legend(fontsize=7)
    ax_ph.set_ylabel("phase [deg]")
    ax_res.axhline(0.0, color="0.5", lw=0.8)
    ax_res.set_ylabel("(data - model) / std\n(o Mt1, [] phase)", fontsize=8)
    ax_res.set_xlabel(f"excitation frequency [Hz]   (chi2/dof = {result.chi2_per_dof:.3g})")
    for ax in (ax_mag, ax_ph, ax_res):
        ax.grid(True, alpha=0.3)
    _save(fig, path)


def plot_tune(
    plan: TuningPlan,
    identified: RigGeometry,
    landscape: Sequence[OperatingPrediction],
    start_curve: MeasuredCurve,
    tuned_curve: MeasuredCurve | None,
    path: Path,
) -> None:
    """The criterion over the pressure window and the start/tuned curves against the prediction."""
    fig = _figure(12.0, 5.0)
    ax_p, ax_c = fig.subplots(1, 2)
    pressures = np.array([p.pressure_pa for p in landscape])
    ax_p.plot(pressures, [p.peak_mt1 for p in landscape], "-", color="C3", label="predicted peak Mt1")
    ax_p.plot(
        pressures,
        [p.mt1_at_lambda1 for p in landscape],
        "--",
        color="C0",
        label="predicted Mt1 at lambda = 1",
    )
    ax_p.axvline(
        plan.chosen.pressure_pa,
        color="k",
        lw=1.0,
        label=f"chosen ({plan.criterion}): {plan.chosen.pressure_pa:.4g} Pa",
    )
    ax_p.axvline(
        plan.start.pressure_pa, color="0.5", lw=1.0, ls=":", label=f"start: {plan.start.pressure_pa:.4g} Pa"
    )
    ax_p.set_xlabel("operating pressure [Pa abs]")
    ax_p.set_ylabel("Mt1 [-]")
    ax_p.set_title("identified model over the reachable pressures", fontsize=9)
    ax_p.legend(fontsize=7)
    curves = [start_curve] + ([tuned_curve] if tuned_curve is not None else [])
    grid = _band(curves)
    for curve, prediction, color, name in (
        (start_curve, plan.start, "0.4", "start"),
        (tuned_curve, plan.chosen, "C3", "tuned"),
    ):
        p = prediction.pressure_pa
        mag, _ = magnitude_and_phase_deg(rig_frf(identified, grid, p, plan.model))
        ax_c.plot(
            grid, mag, color=color, label=f"{name}: predicted at {p:.4g} Pa (peak {prediction.peak_mt1:.4f})"
        )
        if curve is not None:
            ax_c.errorbar(
                curve.frequency_hz, curve.mt1, yerr=Z95 * curve.mt1_std, fmt="o", ms=4, color=color,
                capsize=3, label=f"{name}: measured (95 %)",
            )  # fmt: skip
    ax_c.set_xlabel("excitation frequency [Hz]")
    ax_c.set_ylabel("Mt1 = |X1/U| [-]")
    ax_c.set_title("measured against the identified model", fontsize=9)
    ax_c.legend(fontsize=7)
    for ax in (ax_p, ax_c):
        ax.grid(True, alpha=0.3)
    _save(fig, path)


def _save(fig: Figure, path: Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
