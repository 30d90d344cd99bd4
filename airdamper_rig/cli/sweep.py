"""`airdamper sweep`: the paper's experiment in one command (argument parsing; the engine is
airdamper_rig.experiment.sweep, the stepping decisions airdamper_rig.estimation.sweep_plan).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from airdamper_rig.estimation.sweep_plan import DEFAULT_LAMBDAS, parse_lambdas, target_rel_std_for
from airdamper_rig.experiment.sweep import Sweep, SweepSettings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from airdamper_rig.cli.net import add_net_arguments
    from airdamper_rig.cli.up import add_firmware_argument

    parser.add_argument(
        "--sim", action="store_true", help="bring up the whole graph against the simulated plant"
    )
    add_firmware_argument(parser)
    add_net_arguments(parser)
    parser.add_argument(
        "--lambda",
        dest="lambdas",
        default=",".join(str(v) for v in DEFAULT_LAMBDAS),
        help="frequency ratios: list '0.8,1.0,1.2' or START:STOP:STEP (default 0.5-2.0)",
    )
    parser.add_argument(
        "--zeta-a", type=float, default=0.33, help="commanded air damping ratio (default 0.33)"
    )
    parser.add_argument(
        "--no-damper",
        action="store_true",
        help="the rig without the air damper (the paper's case (i)): the pressure controller is told "
        "(damper_attached false: no fill, valve closed), no pressure wait; --sim unhooks the sim plant's "
        "damper (plant.damper_attached false); on hardware the operator confirms it is detached",
    )
    parser.add_argument(
        "--yes",
        action="store_true",
        help="hardware: the operator has already (de)tached the damper as the sweep needs (no prompt)",
    )
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/sweep-<timestamp>)")
    parser.add_argument(
        "--params",
        type=Path,
        action="append",
        default=[],
        help="extra ROS parameter file(s) for the graph (after rig.yaml and sim.yaml)",
    )
    parser.add_argument(
        "--real-time-factor",
        type=float,
        default=None,
        help="sim only: plant speed relative to wall time (default: config/sim.yaml)",
    )
    parser.add_argument("--no-record", action="store_true", help="do not record a bag of the run")
    precision = parser.add_mutually_exclusive_group()
    precision.add_argument(
        "--target-rel-std",
        type=float,
        default=None,
        help="the estimator's target_rel_std for this sweep (a point is done at this mt1_std/mt1; it stays "
        "set, like target_zeta_a). Default: the estimator's own (config/rig.yaml: 2e-3, the fastest sweep); "
        "identification wants ~3e-4",
    )
    precision.add_argument(
        "--max-error",
        type=float,
        default=None,
        metavar="REL",
        help="every point within REL (relative, e.g. 1e-3) of the true Mt1 with 95 %% joint confidence: "
        "sets target_rel_std from REL and the number of points (17 points, 1e-3: 3.4e-4; about twice the "
        "plant time of the default sweep)",
    )
    parser.add_argument(
        "--point-timeout",
        type=float,
        default=120.0,
        help="wall seconds to wait for one converged point before giving up on it",
    )
    parser.add_argument(
        "--up-timeout",
        type=float,
        default=180.0,
        help="wall seconds to wait for the simulated graph to come up",
    )
    parser.add_argument(
        "--settle-timeout",
        type=float,
        default=180.0,
        help="wall seconds to wait for the damper pressure to settle",
    )


def settings_from_args(args: argparse.Namespace, points: int) -> SweepSettings:
    """The sweep's settings from parsed options (``points`` lambdas: --max-error sets target_rel_std for
    that many); ValueError with a one-line reason for a bad value."""
    target_rel_std = args.target_rel_std
    if args.max_error is not None:
        try:
            target_rel_std = target_rel_std_for(args.max_error, points)
        except ValueError as exc:
            raise ValueError(f"--max-error: {exc}") from None
    return SweepSettings(
        zeta_a=args.zeta_a,
        sim=args.sim,
        firmware=args.firmware,
        no_damper=args.no_damper,
        assume_yes=args.yes,
        params_files=tuple(args.params),
        real_time_factor=args.real_time_factor,
        record=not args.no_record,
        target_rel_std=target_rel_std,
        point_timeout_s=args.point_timeout,
        up_timeout_s=args.up_timeout,
        settle_timeout_s=args.settle_timeout,
    )


def parse_settings(argv: list[str], points: int) -> SweepSettings:
    """Settings from `airdamper sweep` options given as a list (how tune and campaign describe a sweep)."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return settings_from_args(parser.parse_args(argv), points)


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.cli.net import apply_net_arguments
    from airdamper_rig.cli.sigterm import stop_on_sigterm
    from airdamper_rig.cli.up import check_firmware_argument

    apply_net_arguments(args)
    try:
        firmware_error = check_firmware_argument(args)
        if firmware_error:
            raise ValueError(firmware_error)
        lambdas = parse_lambdas(args.lambdas)
        if not (math.isfinite(args.zeta_a) and args.zeta_a > 0):
            raise ValueError(f"--zeta-a must be finite and > 0, got {args.zeta_a}")
        settings = settings_from_args(args, len(lambdas))
    except ValueError as exc:
        print(f"airdamper sweep: {exc}", file=sys.stderr)
        return 2
    out = args.out or Path("runs") / time.strftime("sweep-%Y%m%d-%H%M%S")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"airdamper sweep: cannot create the run folder {out}: {exc.strerror}", file=sys.stderr)
        return 2
    stop_on_sigterm()  # cam off, graph down, partial curve
    return Sweep(settings, lambdas, out.resolve()).execute()
