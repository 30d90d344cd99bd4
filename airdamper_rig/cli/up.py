"""`airdamper up [--sim [--firmware]] [--view] [--only NODE,...] [--params FILE ...] [--one-process]`: the
whole graph, one process per node (like ros2 launch), or every node in one process (``--one-process``, like a
component container).

Loads config/rig.yaml (shared geometry under /**), with --sim config/sim.yaml, with --firmware
config/sim_firmware.yaml (every board its AVR image under simavr), then each --params FILE (later files win).
Waits until every node is visible and answers its parameter services, prefixes each node's output with its
name, keeps per-node logs in the run folder, restarts crashed nodes (bounded, with backoff) and stops
everything on Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from airdamper_rig.cli.net import add_net_arguments, apply_net_arguments
from airdamper_rig.runfolder import utc_now

if TYPE_CHECKING:
    from airdamper_rig.bringup.graph import Graph


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sim", action="store_true", help="add sim_plant and point every node at its boards")
    add_firmware_argument(parser)
    parser.add_argument(
        "--view",
        action="store_true",
        help="add the Foxglove bridge (WebSocket on 127.0.0.1:8765, docs/view.md)",
    )
    parser.add_argument(
        "--params",
        action="append",
        default=[],
        type=Path,
        metavar="FILE",
        help="extra ros2 params file (repeat)",
    )
    parser.add_argument(
        "--run-dir",
        type=Path,
        default=None,
        help="run folder (default: runs/<UTC timestamp> in the current dir)",
    )
    parser.add_argument("--restart-limit", type=int, default=3, help="restarts per node before giving up (3)")
    parser.add_argument(
        "--timeout", type=float, default=60.0, help="seconds to wait for the graph to be up (60)"
    )
    parser.add_argument("--quiet", action="store_true", help="do not echo node output (logs are still kept)")
    parser.add_argument(
        "--only",
        type=lambda text: [n.strip() for n in text.split(",") if n.strip()],
        default=[],
        metavar="NODE[,NODE...]",
        help="start only these nodes (e.g. the drivers on the rig host, the estimator on another)",
    )
    add_net_arguments(parser)
    parser.add_argument(
        "--one-process",
        action="store_true",
        help=(
            "run every node in one process, each on its own executor thread (like rclcpp's "
            "component_container_isolated; about 20 %% less CPU than one process per node)"
        ),
    )


def add_firmware_argument(parser: argparse.ArgumentParser) -> None:
    """``--firmware``: with --sim, every board runs its firmware image under simavr
    (config/sim_firmware.yaml)."""
    parser.add_argument(
        "--firmware",
        action="store_true",
        help="with --sim: every board runs its real firmware under simavr in lockstep with the plant "
        "(config/sim_firmware.yaml; slower than the emulators, docs/firmware.md)",
    )


def check_firmware_argument(args: argparse.Namespace) -> str | None:
    """The one-line error of a --firmware without --sim, or None."""
    if getattr(args, "firmware", False) and not args.sim:
        return "--firmware runs the boards' firmware in the simulated plant: it needs --sim"
    return None


def default_run_dir() -> Path:
    """runs/<UTC timestamp> (with a suffix if that folder exists already)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    path = Path("runs") / stamp
    n = 1
    while path.exists():
        path, n = Path("runs") / f"{stamp}-{n}", n + 1
    return path


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.bringup.ament import ExecutableNotFoundError
    from airdamper_rig.bringup.graph import Graph, GraphError
    from airdamper_rig.net.isolation import ensure_dds_isolation

    if args.restart_limit < 0:
        print("error: --restart-limit must be >= 0", file=sys.stderr)
        return 2
    firmware_error = check_firmware_argument(args)
    if firmware_error:
        print(f"error: {firmware_error}", file=sys.stderr)
        return 2
    apply_net_arguments(args)
    ensure_dds_isolation()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    run_dir = args.run_dir or default_run_dir()
    try:
        graph = Graph(
            run_dir,
            sim=args.sim,
            firmware=args.firmware,
            view=args.view,
            params_files=args.params,
            restart_limit=args.restart_limit,
            echo=not args.quiet,
            only=args.only,
            one_process=args.one_process,
        )
    except (GraphError, ExecutableNotFoundError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    started = utc_now()
    write_graph_run_json(graph, started)  # a killed graph still says what it was
    status = _supervise(graph, stop, args.timeout)
    write_graph_run_json(graph, started, ended=utc_now(), status=status)
    return status


def write_graph_run_json(
    graph: Graph, started: str, ended: str | None = None, status: int | None = None
) -> None:
    """run.json in the graph's run folder (runfolder.py): its params files (copied), the calibration they
    set, each node's port and the IDN of the board its node heard, the exit status."""
    from airdamper_rig.bringup.graph import parameters_set_in
    from airdamper_rig.runfolder import CALIBRATION_KEYS, write_run_json

    boards = {node: {"port": port, **graph.boards.get(node, {})} for node, port in graph.ports.items()}
    write_run_json(
        graph.run_dir,
        started=started,
        ended=ended,
        params_files=graph.params_files,
        calibration=parameters_set_in(graph.params_files, CALIBRATION_KEYS),
        boards=boards,
        extra={"exit_status": status, "nodes": graph.node_names},
    )


def _supervise(graph: Graph, stop: threading.Event, timeout_s: float) -> int:
    """Start, wait for the graph in the background, run until a signal or a node gives up, then stop.

    Exit code 2 when the network guard refused a node (AIRDAMPER_NET), 1 on other failures, else 0.
    """
    from airdamper_rig.net import NetError

    errors: list[tuple[str, int]] = []  # (message, exit code)
    graph.start()
    try:
        threading.Thread(target=_wait_up, args=(graph, timeout_s, stop, errors), daemon=True).start()
        while not stop.wait(0.2) and not errors:
            if graph.supervisor.failed:
                errors.append((f"{', '.join(graph.supervisor.failed)} gave up", 1))
            try:
                graph.check_network()
            except NetError as exc:
                errors.append((str(exc), 2))
    finally:
        for error, _ in errors[:1]:
            graph.report(f"error: {error}; stopping the graph")
        graph.report("stopping the graph")
        graph.stop()
        graph.report(f"stopped; logs in {graph.logs_dir}")
    return errors[0][1] if errors else 0


def _wait_up(graph: Graph, timeout_s: float, stop: threading.Event, errors: list[tuple[str, int]]) -> None:
    from airdamper_rig.bringup.graph import GraphError
    from airdamper_rig.net import NetError

    started = time.monotonic()
    try:
        graph.wait_until_up(timeout_s)
    except NetError as exc:
        errors.append((str(exc), 2))
        return
    except GraphError as exc:
        if not stop.is_set() and not graph.supervisor.failed:
            errors.append((str(exc), 1))
        return
    names = ", ".join(graph.node_names)
    graph.report(f"graph up in {time.monotonic() - started:.1f} s: {names} (run folder {graph.run_dir})")
