"""`airdamper demo` (what `make demo` runs): the whole graph against the simulated plant, the default sweep,
the curve. Equivalent to `airdamper sweep --sim --out runs/demo-<timestamp>` with the default lambda list."""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/demo-<timestamp>)")
    parser.add_argument("--zeta-a", type=float, default=0.33, help="commanded air damping ratio")
    parser.add_argument(
        "--real-time-factor",
        type=float,
        default=None,
        help="plant speed relative to wall time (default: config/sim.yaml)",
    )


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.cli import sweep

    parser = argparse.ArgumentParser()
    sweep.add_arguments(parser)
    out = args.out or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    argv = ["--sim", "--zeta-a", str(args.zeta_a), "--out", str(out)]
    if args.real_time_factor is not None:
        argv += ["--real-time-factor", str(args.real_time_factor)]
    return sweep.run(parser.parse_args(argv))
