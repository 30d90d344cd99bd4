"""`airdamper compare RUN RUN...`: compare measured curves from run folders (or curve.csv files).

Each curve against the first: Mt1 at the common lambdas (interpolated where they differ), the peak and its
lambda, each difference with its combined std and z; the significant ones in a sentence each, and one overlay
figure. The statistics are airdamper_rig.estimation.compare.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "runs", nargs="+", type=Path, metavar="RUN", help="run folders (with curve.csv) or curve.csv files; "
        "the first is the reference",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("compare.png"), help="overlay figure (compare.png)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    parser.add_argument("--labels", help="comma-separated names for the runs (default: folder names)")


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.estimation.compare import compare_all
    from airdamper_rig.report.compare_figures import plot_comparison

    try:
        if len(args.runs) < 2:
            raise ValueError("give at least two runs to compare")
        labels = _labels(args.runs, args.labels)
        curves = [load_curve(path, label) for path, label in zip(args.runs, labels, strict=True)]
        comparisons = compare_all(curves)
    except (ValueError, OSError) as exc:
        print(f"airdamper compare: {_one_line(exc)}", file=sys.stderr)
        return 2
    try:
        plot_comparison(curves, comparisons, args.out)
    except OSError as exc:
        print(f"airdamper compare: cannot write {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    if args.json:
        print(
            json.dumps({"comparisons": [c.as_dict() for c in comparisons], "figure": str(args.out)}, indent=2)
        )
    else:
        print(report_text(comparisons))
        print(f"figure: {args.out}")
    return 0


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.filename:
        return f"cannot read {exc.filename}: {exc.strerror}"
    return str(exc).splitlines()[0]


def _labels(paths: list[Path], text: str | None) -> list[str]:
    if text is None:
        return [(p.parent.name if p.suffix == ".csv" else p.name) or str(p) for p in paths]
    labels = [v.strip() for v in text.split(",")]
    if len(labels) != len(paths):
        raise ValueError(f"--labels names {len(labels)} runs, {len(paths)} given")
    return labels


def load_curve(path: Path, label: str) -> Any:
    """A compare.Curve from a run folder (curve.csv, and the geometry of its params.yaml) or a curve.csv."""
    from airdamper_rig.estimation.compare import Curve
    from airdamper_rig.estimation.curve import read_curve_csv

    csv_path = path / "curve.csv" if path.is_dir() else path
    if not csv_path.is_file():
        raise ValueError(f"{path}: no curve.csv there" if path.is_dir() else f"{path}: no such file")
    return Curve.from_rows(label, read_curve_csv(csv_path), run_geometry(csv_path.parent))


def run_geometry(folder: Path) -> Any:
    """The nominal geometry a run was measured with (the pressure controller's in its params.yaml, as
    `airdamper sweep` writes it), or the default when the folder has none."""
    from airdamper_rig.model.geometry import DEFAULT_GEOMETRY, geometry_from_params_file

    params = folder / "params.yaml"
    return geometry_from_params_file(params, "pressure_controller") if params.is_file() else DEFAULT_GEOMETRY


def report_text(comparisons: list[Any]) -> str:
    """Per pair: the sentences, the peaks, chi2, and the table of point differences."""
    lines = []
    for c in comparisons:
        lines.append(f"{c.other} against {c.reference}:")
        lines += [f"  - {sentence}" for sentence in c.sentences()]
        for name, peak in ((c.reference, c.reference_peak), (c.other, c.other_peak)):
            edge = "" if peak.resolved else " (at the edge of the swept range: not compared)"
            lines.append(
                f"  peak of {name}: Mt1 {peak.mt1:.4f} +/- {peak.mt1_std:.1e} at lambda {peak.lam:.4f} "
                f"+/- {peak.lam_std:.1e}{edge}"
            )
        lines.append(
            f"  chi2 of the point differences: {c.chi2:.1f} for {len(c.points)} points; "
            f"threshold |z| > {c.threshold_z:.2f} (1 % family-wise)"
        )
        if c.skipped_lambdas:
            lines.append(
                f"  not compared (outside {c.other}'s range): "
                + ", ".join(f"{v:.3f}" for v in c.skipped_lambdas)
            )
        lines.append("   lambda    Mt1 ref   Mt1 other   diff %     std %      z")
        for d in c.points:
            mark = "  *" if d.significant else ""
            lines.append(
                f"  {d.lam:7.3f}  {d.reference:9.4f}  {d.other:9.4f}  {100 * d.relative:+7.3f}  "
                f"{100 * d.std / d.reference:7.3f}  {d.z:+6.1f}{mark}"
            )
    return "\n".join(lines)
