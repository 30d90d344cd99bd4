"""`airdamper theory`: the model's tables and curves (Table 3, H-infinity optimum, curves, figures, design,
the paper's discrepancies). Every subcommand prints a human report, or stable-key JSON with --json."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from airdamper_rig.model.geometry import GEOMETRY_PARAMETERS

if TYPE_CHECKING:
    from airdamper_rig.model.geometry import RigGeometry

SUBCOMMANDS = ("table3", "hinf", "curve", "figures", "design", "discrepancies")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="theory_command", metavar="SUBCOMMAND", required=True)
    table3 = sub.add_parser(
        "table3", help="Table 3 reproduced: lambda = 1 optimum for the paper's 12 k values"
    )
    _common(table3, geometry=False)
    table3.add_argument("--zeta1", type=float, default=None, help="system damping ratio (default 0.133)")

    hinf = sub.add_parser("hinf", help="H-infinity (peak-minimising) zeta_a beside the lambda = 1 optimum")
    _common(hinf, geometry=False)
    hinf.add_argument(
        "--k", type=_float_list, default=None, help="comma-separated k values (default: Table 3's)"
    )
    hinf.add_argument("--zeta1", type=float, default=None, help="system damping ratio (default 0.133)")
    hinf.add_argument("--model", choices=("paper", "physical"), default="paper", help="damper model")
    hinf.add_argument("--tank-volume-ratio", type=float, default=60.0, help="Nt for --model physical")

    curve = sub.add_parser("curve", help="Mt1 and phase vs lambda (case 1 / paper / physical): CSV + PNG")
    _common(curve, geometry=True)
    curve.add_argument("--k", type=float, help="air spring rate ratio k (with --zeta-a)")
    curve.add_argument("--zeta-a", type=float, help="air damping ratio zeta_a (with --k)")
    curve.add_argument(
        "--pressure-pa", type=float, help="absolute operating pressure [Pa] (instead of k, zeta_a)"
    )
    curve.add_argument("--lambda-max", type=float, default=3.0, help="largest frequency ratio (default 3)")
    curve.add_argument("--points", type=int, default=601, help="number of lambda points (default 601)")
    curve.add_argument("--log-y", action="store_true", help="logarithmic Mt1 axis")
    curve.add_argument(
        "--out", type=Path, default=Path("theory_curve"), help="output folder (curve.csv, curve.png)"
    )

    figures = sub.add_parser("figures", help="redraw Figs 2-4, 6-12, 14-16 from the model")
    _common(figures, geometry=True)
    figures.add_argument("--out", type=Path, required=True, help="output folder for the PNG files")

    design = sub.add_parser("design", help="pi/Nt and capillary dimensions that reach (k, zeta_a)")
    _common(design, geometry=True)
    design.add_argument("--k", type=float, required=True, help="target air spring rate ratio k")
    design.add_argument("--zeta-a", type=float, required=True, help="target air damping ratio zeta_a")
    design.add_argument("--pressure-pa", type=float, help="operating pressure [Pa abs]: gives the Nt needed")
    design.add_argument(
        "--pressure-min-pa", type=float, default=101325.0, help="window for the best pressure"
    )
    design.add_argument("--pressure-max-pa", type=float, default=6.0e5, help="window for the best pressure")

    disc = sub.add_parser("discrepancies", help="every known error of the paper, with the corrected value")
    _common(disc, geometry=True)


def run(args: argparse.Namespace) -> int:
    handlers: dict[str, Callable[[argparse.Namespace], Any]] = {
        "table3": _table3,
        "hinf": _hinf,
        "curve": _curve,
        "figures": _figures,
        "design": _design,
        "discrepancies": _discrepancies,
    }
    try:
        result, text = handlers[args.theory_command](args)
    except ValueError as exc:
        print(f"airdamper theory {args.theory_command}: error: {exc}", file=sys.stderr)
        return 2
    try:
        print(json.dumps(result, indent=2, allow_nan=False) if args.json else text)
    except BrokenPipeError:  # e.g. piped into `head`: not an error of ours
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - keeps the interpreter's final flush quiet
    return 0


def _common(parser: argparse.ArgumentParser, *, geometry: bool) -> None:
    parser.add_argument("--json", action="store_true", help="machine-readable output (stable keys)")
    if not geometry:
        return
    parser.add_argument("--params", type=Path, help="ROS parameter file with the geometry under /**")
    group = parser.add_argument_group("geometry (SI units; override --params and the defaults)")
    for name, spec in GEOMETRY_PARAMETERS.items():
        group.add_argument(
            f"--{name.replace('_', '-')}", dest=f"geom_{name}", type=float, help=spec.description
        )


def _float_list(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    return values


def _geometry(args: argparse.Namespace) -> RigGeometry:
    from airdamper_rig.model.geometry import RigGeometry, geometry_from_params_file

    base = geometry_from_params_file(args.params) if args.params else RigGeometry()
    overrides = {
        n: getattr(args, f"geom_{n}") for n in GEOMETRY_PARAMETERS if getattr(args, f"geom_{n}") is not None
    }
    return base.replace(**overrides) if overrides else base


def _zeta1(args: argparse.Namespace) -> float:
    from airdamper_rig.model.discrepancies import PAPER_ZETA1

    return PAPER_ZETA1 if args.zeta1 is None else args.zeta1


def _table3(args: argparse.Namespace) -> tuple[list[dict[str, float]], str]:
    import numpy as np

    from airdamper_rig.model import optima
    from airdamper_rig.model.discrepancies import PAPER_TABLE3

    zeta1 = _zeta1(args)
    ks = np.array(optima.TABLE3_K)
    zeta_opt = optima.zeta_a_opt_lambda1(ks, zeta1)
    mt1 = optima.mt1_min_lambda1(ks, zeta1)
    rows = [
        {
            "k": float(k),
            "mt1_min": float(m),
            "zeta_a_opt": float(z),
            "paper_mt1_min": PAPER_TABLE3[float(k)][0],
            "paper_zeta_a_opt": PAPER_TABLE3[float(k)][1],
        }
        for k, m, z in zip(ks, mt1, zeta_opt, strict=True)
    ]
    lines = [
        f"Table 3: optimum zeta_a at lambda = 1 (paper's Maxwell model, zeta1 = {zeta1:g}); closed form",
        f"{'k':>6} {'Mt1_min':>8} {'zeta_a_opt':>10} | {'paper Mt1':>9} {'paper zeta':>10}",
    ]
    for r in rows:
        flag = "  <- paper zeta_a_opt off" if abs(r["zeta_a_opt"] - r["paper_zeta_a_opt"]) > 0.01 else ""
        lines.append(
            f"{r['k']:6.3f} {r['mt1_min']:8.3f} {r['zeta_a_opt']:10.3f} | "
            f"{r['paper_mt1_min']:9.3f} {r['paper_zeta_a_opt']:10.2f}{flag}"
        )
    return rows, "\n".join(lines)


def _hinf(args: argparse.Namespace) -> tuple[list[dict[str, float]], str]:
    from airdamper_rig.model import optima

    zeta1 = _zeta1(args)
    nt = args.tank_volume_ratio if args.model == "physical" else None
    rows = []
    for k in args.k or optima.TABLE3_K:
        h = optima.hinf_optimum(k, zeta1, model=args.model, tank_volume_ratio=nt)
        if args.model == "paper":
            z1_opt = float(optima.zeta_a_opt_lambda1(k, zeta1))
        else:
            z1_opt = optima.zeta_a_opt_lambda1_numeric(k, zeta1, model=args.model, tank_volume_ratio=nt)
        peak1, lam1 = optima.peak_transmissibility(k, z1_opt, zeta1, model=args.model, tank_volume_ratio=nt)
        rows.append(
            {
                "k": h.k,
                "zeta_a_opt": h.zeta_a_opt,
                "peak_mt1": h.peak_mt1,
                "lambda_peak": h.lambda_peak,
                "lambda1_zeta_a_opt": z1_opt,
                "lambda1_peak_mt1": peak1,
                "lambda1_lambda_peak": lam1,
                "peak_excess": peak1 / h.peak_mt1 - 1.0,
            }
        )
    model = args.model + (f", Nt = {nt:g}" if nt else "")
    lines = [
        f"H-infinity (peak-minimising) zeta_a vs the lambda = 1 optimum ({model} model, zeta1 = {zeta1:g})",
        f"{'k':>6} | {'zeta_a':>7} {'peak':>6} {'at lam':>6} | {'lam=1 zeta_a':>12} {'peak':>6} {'at lam':>6}"
        f" {'excess':>7}",
    ]
    for r in rows:
        lines.append(
            f"{r['k']:6.3f} | {r['zeta_a_opt']:7.4f} {r['peak_mt1']:6.3f} {r['lambda_peak']:6.3f} | "
            f"{r['lambda1_zeta_a_opt']:12.4f} {r['lambda1_peak_mt1']:6.3f} {r['lambda1_lambda_peak']:6.3f} "
            f"{r['peak_excess']:7.1%}"
        )
    return rows, "\n".join(lines)


def _operating_point(args: argparse.Namespace, geom: RigGeometry) -> tuple[float, float, float | None]:
    from airdamper_rig.model import damper

    if args.pressure_pa is not None:
        if args.k is not None or args.zeta_a is not None:
            raise ValueError("give either --pressure-pa or --k with --zeta-a, not both")
        props = damper.damper_properties(geom, args.pressure_pa)
        return float(props.k), float(props.zeta_a), float(args.pressure_pa)
    if args.k is None or args.zeta_a is None:
        raise ValueError("give --k and --zeta-a, or --pressure-pa (with the geometry)")
    for name, value in (("k", args.k), ("zeta_a", args.zeta_a)):
        if not math.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return args.k, args.zeta_a, None


def _curve(args: argparse.Namespace) -> tuple[dict[str, Any], str]:
    import numpy as np

    from airdamper_rig.model import optima
    from airdamper_rig.report import theory_figures as tf

    geom = _geometry(args)
    k, zeta_a, pressure = _operating_point(args, geom)
    if not (math.isfinite(args.lambda_max) and args.lambda_max > 0):
        raise ValueError(f"lambda_max must be a finite number > 0, got {args.lambda_max!r}")
    if args.points < 2:
        raise ValueError(f"points must be >= 2, got {args.points}")
    curve = tf.theory_curve(geom, k, zeta_a, np.linspace(0.0, args.lambda_max, args.points))
    csv_path, png_path = args.out / "curve.csv", args.out / "curve.png"
    tf.write_curve_csv(curve, csv_path)
    title = f"k = {k:.3g}, zeta_a = {zeta_a:.3g}" + (f" (pi = {pressure:.6g} Pa abs)" if pressure else "")
    tf.plot_theory_curve(
        curve, png_path, log_y=args.log_y, title=title + f", Nt = {geom.tank_volume_ratio:g}"
    )
    peaks = {}
    for model in ("case1", "paper", "physical"):
        m, lam = optima.peak_transmissibility(
            k, zeta_a, geom.system_damping_ratio, model=model, tank_volume_ratio=geom.tank_volume_ratio
        )
        peaks[model] = {"peak_mt1": m, "lambda_peak": lam, "frequency_hz_peak": float(geom.frequency_hz(lam))}
    result = {
        "k": k,
        "zeta_a": zeta_a,
        "pressure_pa": pressure,
        "zeta1": geom.system_damping_ratio,
        "tank_volume_ratio": geom.tank_volume_ratio,
        "natural_frequency_hz": geom.natural_frequency_hz,
        "csv": str(csv_path),
        "png": str(png_path),
        "peaks": peaks,
    }
    lines = [f"{title}, zeta1 = {geom.system_damping_ratio:g}, Nt = {geom.tank_volume_ratio:g}"]
    for model, p in peaks.items():
        lines.append(
            f"  {tf.MODEL_LABELS[model]:<26} peak Mt1 {p['peak_mt1']:.3f} at lambda {p['lambda_peak']:.3f}"
            f" ({p['frequency_hz_peak']:.3f} Hz)"
        )
    lines.append(f"wrote {csv_path} and {png_path}")
    return result, "\n".join(lines)


def _figures(args: argparse.Namespace) -> tuple[list[dict[str, str]], str]:
    from airdamper_rig.report import theory_figures as tf

    drawn = tf.draw_paper_figures(args.out, _geometry(args))
    return drawn, "\n".join(f"{d['path']}  {d['title']}" for d in drawn)


def _design(args: argparse.Namespace) -> tuple[dict[str, Any], str]:
    from dataclasses import asdict

    from airdamper_rig.model import damper, optima

    geom = _geometry(args)
    point = damper.design_point(geom, args.k, args.zeta_a, pressure_pa=args.pressure_pa)
    best = {
        f"{model}_{criterion}": asdict(
            optima.best_pressure(
                geom, args.pressure_min_pa, args.pressure_max_pa, criterion=criterion, model=model
            )
        )
        for model in ("paper", "physical")
        for criterion in optima.CRITERIA
    }
    result = {**asdict(point), "geometry": geom.as_dict(), "best_pressure_for_geometry": best}
    lines = [
        f"design for k = {point.k:g}, zeta_a = {point.zeta_a:g} (cylinder, mass and spring of the geometry):",
        f"  pi/Nt                 {point.pi_over_nt_pa:10.1f} Pa",
        f"  pressure at Nt = {point.tank_volume_ratio:<6.4g} {point.pressure_pa:10.0f} Pa abs",
        f"  l_pipe / d_pipe^4     {point.pipe_length_over_d4_per_m3:10.4g} 1/m^3",
        f"  d_pipe for l_pipe = {point.pipe_length_m:g} m:  {point.pipe_diameter_for_length_m * 1e3:.3f} mm",
        f"  l_pipe for d_pipe = {point.pipe_diameter_m * 1e3:g} mm: {point.pipe_length_for_diameter_m:.3f} m",
        f"  dashpot c_a {point.dashpot_n_s_per_m:.3f} N s/m, Q2 = zeta_a sqrt(k) = {point.q2:.4f}",
        f"best pressure of this geometry in [{args.pressure_min_pa:g}, {args.pressure_max_pa:g}] Pa abs:",
    ]
    for name, b in best.items():
        edge = " (window edge)" if b["at_window_edge"] else ""
        lines.append(
            f"  {name:<18} {b['pressure_pa']:10.0f} Pa{edge}: k {b['k']:.3f}, zeta_a {b['zeta_a']:.3f}, "
            f"Mt1(1) {b['mt1_at_lambda1']:.3f}, peak {b['peak_mt1']:.3f} at lambda {b['lambda_peak']:.3f}"
        )
    return result, "\n".join(lines)


def _discrepancies(args: argparse.Namespace) -> tuple[list[dict[str, Any]], str]:
    from airdamper_rig.model.discrepancies import known_discrepancies

    items = known_discrepancies(_geometry(args))
    lines = []
    for d in items:
        lines += [
            f"[{d.id}] {d.where}",
            f"  paper:   {d.paper}",
            f"  correct: {d.correct}",
            f"  why:     {d.why}",
        ]
    return [d.as_dict() for d in items], "\n".join(lines)
