"""`airdamper <verb> ...`: dispatch to one module per verb.

Each verb module in airdamper_rig/cli/ provides ``add_arguments(parser)`` and ``run(args) -> int`` and imports
its heavy dependencies (rclpy, matplotlib, rosbags) inside ``run`` so that ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# verb -> (module, one-line help)
VERBS: dict[str, tuple[str, str]] = {
    "demo": ("airdamper_rig.cli.demo", "the default simulated sweep: whole graph, sweep, curve (make demo)"),
    "theory": ("airdamper_rig.cli.theory", "the model's tables and curves (Table 3, H-infinity, figures)"),
    "up": ("airdamper_rig.cli.up", "start the whole graph, one process per node (like ros2 launch)"),
    "run": ("airdamper_rig.cli.run", "start one node, resolved like ros2 run"),
    "param": ("airdamper_rig.cli.param", "get/set/list/describe/dump/load parameters (like ros2 param)"),
    "bag": ("airdamper_rig.cli.bag", "record/play/info/replay rosbag2 bags (like ros2 bag)"),
    "net": (
        "airdamper_rig.cli.net",
        "secured multi-host DDS: lab CA, host certificates, check (TLS over TCP)",
    ),
    "view": ("airdamper_rig.cli.view", "a local live page of the running graph (traces, curve, theory)"),
    "sweep": (
        "airdamper_rig.cli.sweep",
        "the experiment: set zeta_a, step lambda, measure Mt1, write the curve",
    ),
    "campaign": (
        "airdamper_rig.cli.campaign",
        "a family of sweeps from a YAML file on one graph (the paper's three experiments: paper.yaml)",
    ),
    "compare": (
        "airdamper_rig.cli.compare",
        "compare curves of run folders: differences with combined std and z, an overlay figure",
    ),
    "fit": ("airdamper_rig.cli.fit", "identify the rig (f1, zeta1, k, zeta_a) from measured curve(s)"),
    "tune": (
        "airdamper_rig.cli.tune",
        "identify the rig, choose and command the best pressure, verify it",
    ),
    "boards": ("airdamper_rig.cli.boards", "find the serial boards, identify them, map the nodes onto them"),
    "commission": (
        "airdamper_rig.cli.commission",
        "boards, check, calibrate, identify, tune, verify: commission the rig into one folder",
    ),
    "check": ("airdamper_rig.cli.check", "the pre-flight check: boards, LVDTs, valve, cam, pressure"),
    "calibrate": ("airdamper_rig.cli.calibrate", "calibrate an LVDT or the pressure transducer, guided"),
    "runs": ("airdamper_rig.cli.runs", "list the run folders with their key figures"),
}


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """The parser of every verb (``verb`` None), or one that knows the arguments of ``verb`` only: each verb's
    module is imported to add its arguments, and importing all of them cost every command about 0.3 s of
    CPU (the others still appear in ``--help`` and as choices, from VERBS)."""
    parser = argparse.ArgumentParser(prog="airdamper", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for name, (module_name, help_text) in VERBS.items():
        verb_parser = sub.add_parser(name, help=help_text, description=help_text)
        if verb is None or name == verb:
            module = importlib.import_module(module_name)
            module.add_arguments(verb_parser)
            verb_parser.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from airdamper_rig.net import NetError

    argv = sys.argv[1:] if argv is None else argv
    try:
        if argv[:1] == ["run"]:
            # `airdamper run <exe> --ros-args ...`: everything after the executable goes through verbatim.
            from airdamper_rig.cli import run as run_verb

            return run_verb.main(argv[1:])
        args = build_parser(argv[0] if argv[:1] and argv[0] in VERBS else "").parse_args(argv)
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except NetError as exc:  # AIRDAMPER_NET set but unusable: fail closed, one line (docs/network.md)
        print(f"airdamper: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
