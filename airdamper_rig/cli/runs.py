"""`airdamper runs [DIR]`: the run folders under DIR (default runs/) with their key figures: what made them,
when, points, peak, operating point (mean pressure, zeta_a, k of the curve's rows), dwells without a point.
A folder whose files are damaged is listed with the reason; the others are unaffected."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "root", nargs="?", type=Path, default=Path("runs"), help="folder to list (default runs/)"
    )
    parser.add_argument("--json", action="store_true", help="one JSON object per run folder, in a list")


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.runfolder import find_runs, runs_table, summarise_run

    if not args.root.is_dir():
        print(f"airdamper runs: {args.root} is not a folder", file=sys.stderr)
        return 2
    summaries = [summarise_run(folder) for folder in find_runs(args.root)]
    if args.json:
        print(json.dumps([{**asdict(s), "folder": str(s.folder)} for s in summaries], indent=2, default=str))
    elif summaries:
        print(runs_table(summaries, args.root))
    else:
        print(f"no run folders under {args.root}")
    return 0
