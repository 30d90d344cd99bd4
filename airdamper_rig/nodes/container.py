"""Every node of the graph in one process, each on its own executor thread: rclpy's equivalent of rclcpp's
component_container_isolated (`airdamper up --one-process`; bringup/graph.py starts it as
``python -m airdamper_rig.nodes.container``; nodes.executors.NodeExecutors).

Usage: ``container NAME=EXECUTABLE ... --ros-args --params-file FILE ...``. Each ``NAME=EXECUTABLE`` builds
the node class of that executable renamed to NAME (``__node:=NAME``, the same remap the multi-process graph
passes), in the order given; the ``--ros-args`` after them (the params files) apply to every node, which picks
its own section by name. The nodes are the same classes as in their own processes: one topic per message,
the same parameters, services and diagnostics; only the process (its GIL and its DDS participant) is shared.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import partial

from rclpy.node import Node

from airdamper_rig.nodes.cam_motor import CamMotor
from airdamper_rig.nodes.executors import spin_nodes
from airdamper_rig.nodes.lvdt_publisher import LvdtPublisher
from airdamper_rig.nodes.pressure_controller import PressureController
from airdamper_rig.nodes.sim_plant import SimPlant
from airdamper_rig.nodes.transmissibility_estimator import TransmissibilityEstimator

NodeClass = Callable[..., Node]
NODE_CLASSES: dict[str, NodeClass] = {
    "sim_plant": SimPlant,
    "cam_motor": CamMotor,
    "lvdt_publisher": LvdtPublisher,
    "pressure_controller": PressureController,
    "transmissibility_estimator": TransmissibilityEstimator,
}


def parse_nodes(argv: list[str]) -> tuple[list[tuple[str, str]], list[str]]:
    """(name, executable) pairs before ``--ros-args``, and the rest; ValueError naming a bad one."""
    split = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    pairs = []
    for item in argv[:split]:
        name, sep, executable = item.partition("=")
        if not sep or not name or executable not in NODE_CLASSES:
            raise ValueError(
                f"expected NAME=EXECUTABLE with EXECUTABLE one of {sorted(NODE_CLASSES)}, got {item!r}"
            )
        pairs.append((name, executable))
    if not pairs:
        raise ValueError("no node given (NAME=EXECUTABLE ...)")
    return pairs, argv[split:]


def main(args: list[str] | None = None) -> int:
    argv = sys.argv if args is None else args
    try:
        pairs, ros_args = parse_nodes(argv[1:])
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    factories = [
        partial(NODE_CLASSES[executable], cli_args=["--ros-args", "-r", f"__node:={name}"])
        for name, executable in pairs
    ]
    return spin_nodes(factories, [argv[0], *ros_args])


if __name__ == "__main__":
    raise SystemExit(main())
