"""`airdamper fit CURVE.csv [CURVE.csv ...]`: identify the rig from measured curves.

A weighted least-squares fit of the model's complex FRF to the measured Mt1 and phase (weighted by their
std), jointly over several curves at different pressures; each parameter with std and 95 % interval,
chi2/dof, the correlation of the free parameters, the residuals, and what the fit implies for the physical
rig (spring rate, effective capillary diameter). Method: docs/identification.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from airdamper_rig.estimation.identification import FitResult, MeasuredCurve
    from airdamper_rig.model.geometry import RigGeometry

LABELS = {
    "natural_frequency_hz": "f1 [Hz]",
    "system_damping_ratio": "zeta1",
    "k": "k",
    "zeta_a": "zeta_a",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "curves",
        nargs="+",
        type=Path,
        metavar="CURVE.csv|FRF.uff",
        help="measured curve(s): curve.csv, or UFF 58 files (frf.uff, or an FRF measured elsewhere: without "
        "stds its points get equal relative weights and the uncertainties come from the scatter)",
    )
    parser.add_argument(
        "--params",
        type=Path,
        help="ROS parameter file with the nominal geometry under /** (default: built in)",
    )
    parser.add_argument(
        "--model", choices=("physical", "paper"), default="physical", help="damper model (default physical)"
    )
    parser.add_argument(
        "--free",
        help="comma-separated free parameters out of natural_frequency_hz, system_damping_ratio, k, zeta_a "
        "(default: all but k for one pressure, all four for curves at several pressures)",
    )
    parser.add_argument(
        "--pressure-pa",
        type=float,
        help="operating pressure [Pa abs] for curves without a pressure_pa column",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    parser.add_argument("--out", type=Path, help="write fit.json and fit.png into this folder")


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.estimation.identification import (
        IdentificationError,
        fit_curves,
        fit_curves_from_scatter,
    )

    try:
        geometry = _nominal_geometry(args.params)
        curves, with_stds = load_curves_and_stds(args.curves, geometry, args.pressure_pa)
        free = None if args.free is None else [n.strip() for n in args.free.split(",") if n.strip()]
        fit = fit_curves if with_stds else fit_curves_from_scatter
        result = fit(curves, geometry, model=args.model, free=free)
    except (IdentificationError, ValueError, OSError) as exc:
        print(f"airdamper fit: {_one_line(exc)}", file=sys.stderr)
        return 2
    if args.out is not None:
        try:
            write_outputs(result, args.out)
        except OSError as exc:
            print(f"airdamper fit: cannot write to {args.out}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    try:
        print(json.dumps(result.as_dict(), indent=2) if args.json else report_text(result))
    except BrokenPipeError:  # e.g. piped into `head`: not an error of ours
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - keeps the interpreter's final flush quiet
    return 0


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.filename:
        return f"cannot read {exc.filename}: {exc.strerror}"
    return str(exc).splitlines()[0]


def _nominal_geometry(params: Path | None) -> RigGeometry:
    from airdamper_rig.model.geometry import DEFAULT_GEOMETRY, geometry_from_params_file

    return geometry_from_params_file(params) if params else DEFAULT_GEOMETRY


def load_curves(
    paths: list[Path], geometry: RigGeometry, pressure_pa: float | None = None
) -> list[MeasuredCurve]:
    """Read curve.csv (or UFF 58) files into MeasuredCurves (labelled by file name)."""
    return load_curves_and_stds(paths, geometry, pressure_pa)[0]


def load_curves_and_stds(
    paths: list[Path], geometry: RigGeometry, pressure_pa: float | None = None
) -> tuple[list[MeasuredCurve], bool]:
    """MeasuredCurves from curve.csv and UFF 58 files (each FRF of a UFF file one curve), and whether they
    came with stds (ours do; an analyser's FRF usually not). ValueError when some do and some do not."""
    from airdamper_rig.estimation.curve import read_curve_csv
    from airdamper_rig.estimation.frf_files import read_frf_uff
    from airdamper_rig.estimation.identification import ASSUMED_REL_STD, curve_from_rows

    tables: list[tuple[list[dict[str, float]], str]] = []
    for path in paths:
        if path.suffix.lower() == ".uff":
            frfs = read_frf_uff(path)
            tables += [
                (f.rows, _label(path) + (f"#{i + 1}" if len(frfs) > 1 else "")) for i, f in enumerate(frfs)
            ]
        else:
            tables.append((read_curve_csv(path), _label(path)))
    has_stds = [all("mt1_std" in row for row in rows) for rows, _ in tables]
    if any(has_stds) and not all(has_stds):
        bare = [label for (_, label), ok in zip(tables, has_stds, strict=True) if not ok]
        raise ValueError(f"{', '.join(bare)} carry no stds while the other curves do: fit them separately")
    for rows, _ in tables:
        for row in rows:
            row.setdefault("mt1_std", ASSUMED_REL_STD * row["mt1"])
    curves = [curve_from_rows(rows, geometry, label=label, pressure_pa=pressure_pa) for rows, label in tables]
    return curves, all(has_stds)


def _label(path: Path) -> str:
    return f"{path.parent.name}/{path.name}" if path.parent.name else path.name


def write_outputs(result: FitResult, out: Path) -> None:
    """fit.json (the --json object) and fit.png into ``out``."""
    from airdamper_rig.report.identification_figures import plot_fit

    out.mkdir(parents=True, exist_ok=True)
    (out / "fit.json").write_text(json.dumps(result.as_dict(), indent=2) + "\n")
    plot_fit(result, out / "fit.png")


def report_text(result: FitResult) -> str:
    """The human report: parameters, fit statistics, correlation, implied physics, findings, residuals."""
    n_points = sum(c.curve.size for c in result.curves)
    pressures = ", ".join(f"{c.pressure_pa:.6g}" for c in result.curves)
    lines = [
        f"fit of {len(result.curves)} curve(s), {n_points} points, at {pressures} Pa abs; "
        f"model {result.model}; free: {', '.join(result.free)}",
        f"parameters at {result.reference_pressure_pa:.6g} Pa:",
        f"  {'':22} {'value':>10} {'std':>9}   {'95 % interval':^23} {'nominal':>9} {'change':>8}",
    ]
    for name, estimate in result.parameters.items():
        lo, hi = estimate.ci95
        tag = "" if estimate.free else " (derived)" if name == "k" else " (fixed)"
        lines.append(
            f"  {name + tag:22} {estimate.value:10.5g} {estimate.std:9.2g}   [{lo:10.5g}, {hi:10.5g}] "
            f"{estimate.nominal:9.4g} {100 * estimate.change_from_nominal:+7.2f}%"
        )
    lines.append(
        f"chi2/dof = {result.chi2_per_dof:.3g} (chi2 = {result.chi2:.4g}, dof = {result.dof}, "
        f"p = {result.p_value:.2g}){'; covariance scaled by chi2/dof' if result.covariance_scaled else ''}"
    )
    lines.append("correlation of the free parameters:")
    lines.append("  " + " " * 22 + "".join(f"{LABELS[n]:>9}" for n in result.free))
    for name, row in zip(result.free, result.correlation, strict=True):
        lines.append(f"  {name:22}" + "".join(f"{v:9.4f}" for v in row))
    g = result.nominal_geometry
    lines.append(
        f"implied for the physical rig (m1 = {g.sprung_mass_kg:g} kg, l_pipe = {g.pipe_length_m:g} m, "
        f"mu = {g.air_viscosity_pa_s:g} Pa s as nominal):"
    )
    for name, estimate in result.implied.items():
        lines.append(
            f"  {name:22} {estimate.value:10.5g} +/- {estimate.std:.2g}   (nominal {estimate.nominal:.5g})"
        )
    if len(result.curves) > 1:
        lines.append("operating point of each curve:")
        for c in result.curves:
            lines.append(
                f"  {c.pressure_pa:9.6g} Pa: k = {c.k.value:.5g} +/- {c.k.std:.2g}, "
                f"zeta_a = {c.zeta_a.value:.5g} +/- {c.zeta_a.std:.2g}  ({c.curve.label})"
            )
    lines.append("findings:")
    lines.extend(f"  - {sentence}" for sentence in result.findings())
    lines.append("residuals (data - model) / std:")
    lines.append(f"  {'f [Hz]':>8} {'Mt1':>9} {'model':>9} {'r':>6}  {'phase':>9} {'model':>9} {'r':>6}")
    from airdamper_rig.model.frf import magnitude_and_phase_deg

    for c in result.curves:
        mag, phase = magnitude_and_phase_deg(c.frf)
        for i in range(c.curve.size):
            data = c.curve
            lines.append(
                f"  {data.frequency_hz[i]:8.4f} {data.mt1[i]:9.5f} {mag[i]:9.5f} {c.mt1_residual[i]:+6.2f}  "
                f"{data.phase_deg[i]:9.3f} {phase[i]:9.3f} {c.phase_residual[i]:+6.2f}"
            )
    return "\n".join(lines)
