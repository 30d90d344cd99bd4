"""`airdamper demo`: what `make demo` runs. Until the sweep lands it prints the theory report."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs", help="parent folder of the run folder")


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.cli import theory

    return theory.run(theory_args(["table3"]))


def theory_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    from airdamper_rig.cli import theory

    theory.add_arguments(parser)
    return parser.parse_args(argv)
