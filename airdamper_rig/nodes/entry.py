"""Entry points of the node executables (setup.py console_scripts) and of the one-process graph
(``python -m airdamper_rig.nodes.entry container ...``): the stop signals are caught before any heavy import
(nodes/stop_signals.py), then the node module is imported and its ``main`` run. A signal that came during the
import ends the process with exit code 0 before any node is built.
"""

from __future__ import annotations

import importlib
import sys

from airdamper_rig.nodes.stop_signals import catch_stop_signals, stop_requested


def run(module: str) -> int:
    """Catch the stop signals, import ``module`` (a node module or the container), run its ``main()``."""
    catch_stop_signals()
    main = importlib.import_module(module).main
    return 0 if stop_requested() else int(main())


def cam_motor() -> int:
    return run("airdamper_rig.nodes.cam_motor")


def lvdt_publisher() -> int:
    return run("airdamper_rig.nodes.lvdt_publisher")


def pressure_controller() -> int:
    return run("airdamper_rig.nodes.pressure_controller")


def transmissibility_estimator() -> int:
    return run("airdamper_rig.nodes.transmissibility_estimator")


def sim_plant() -> int:
    return run("airdamper_rig.nodes.sim_plant")


def bag_recorder() -> int:
    return run("airdamper_rig.nodes.bag_recorder")


def foxglove_bridge() -> int:
    return run("airdamper_rig.nodes.foxglove_bridge")


def container() -> int:
    return run("airdamper_rig.nodes.container")


if __name__ == "__main__":  # python -m airdamper_rig.nodes.entry EXECUTABLE [ARGS ...]
    raise SystemExit(run(f"airdamper_rig.nodes.{sys.argv.pop(1)}"))
