"""`airdamper boards [--sim] [--write FILE]`: find the rig's serial boards, say who each is, map the nodes.

Probes /dev/serial/by-id/* first, then ttyUSB*/ttyACM* (with --sim: the simulated rig's links instead),
waits out each Arduino's DTR reset, asks IDN and prints port, kind, name, firmware and rate. ``--write``
writes a params file that gives each hardware node's ``port``: by EEPROM name, else by kind where the kind
is unique; two unnamed LVDT boards are told apart by moving the sprung mass (the sim moves it with --sim).
A port that does not answer, answers garbage, an ambiguity or a wrong kind: one line each, exit 1.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from airdamper_rig.cli.rig_access import AccessError, Operator, SimOperator, SimRig, add_sim_arguments
from airdamper_rig.commissioning.boards import (
    HARDWARE_NODES,
    PROBE_TIMEOUT_S,
    BoardInfo,
    NodeMap,
    ProbeFailure,
    board_table,
    candidate_ports,
    map_nodes,
    moved_board,
    node_kind,
    ports_document,
    probe_ports,
)
from airdamper_rig.runfolder import write_text_atomically

MOTION_TIMEOUT_S = 30.0
NOWHERE = Path("/nonexistent")
LVDT_WATCH_RATE_HZ = 250.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_sim_arguments(parser)
    parser.add_argument("--write", type=Path, metavar="FILE", help="write the ports file (node -> port)")
    parser.add_argument("--json", action="store_true", help="print the boards and the mapping as JSON")
    parser.add_argument(
        "--timeout",
        type=float,
        default=PROBE_TIMEOUT_S,
        help=f"seconds per port (default {PROBE_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--run-dir",
        type=Path,
        default=None,
        help="--sim: folder for sim_plant's logs (default runs/boards-*)",
    )


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.commissioning.session import SessionError

    sim: SimRig | None = None
    try:
        if args.sim:
            run_dir = args.run_dir or Path("runs") / time.strftime("boards-%Y%m%d-%H%M%S")
            sim = SimRig(run_dir.resolve(), args.params, args.real_time_factor).start()
        elif args.yes:
            raise AccessError("--yes needs --sim: on the real rig a person moves the sprung mass")
        operator = SimOperator(sim, args.yes) if sim is not None else Operator()
        found = discover(operator, sim, args.timeout, args.params)
    except (AccessError, SessionError) as exc:
        print(f"airdamper boards: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nairdamper boards: interrupted", file=sys.stderr)
        return 130
    finally:
        if sim is not None:
            sim.close()
    print(json.dumps(found.as_dict(), indent=2) if args.json else found.report())
    for line in found.problems:
        print(f"airdamper boards: {line}", file=sys.stderr)
    if args.write is not None and found.mapping.complete:
        write_ports_file(args.write, found)
        print(f"ports file: {args.write}", file=sys.stderr)
    elif args.write is not None:
        print(f"airdamper boards: {args.write} not written: not every node has its board", file=sys.stderr)
    return 0 if not found.problems else 1


@dataclass
class Discovery:
    """What `airdamper boards` found: every port's answer, the mapping, the problems (one line each)."""

    results: list[BoardInfo | ProbeFailure]
    mapping: NodeMap
    problems: list[str] = field(default_factory=list)
    device_dir: Path | None = None  # the simulated rig's links

    @property
    def boards(self) -> list[BoardInfo]:
        return [r for r in self.results if isinstance(r, BoardInfo)]

    def report(self) -> str:
        lines = [board_table(self.results)]
        for node, board in self.mapping.assigned.items():
            lines.append(f"{node:20} -> {board.port}  (by {self.mapping.how[node]})")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        return {
            "boards": [r.as_dict() for r in self.boards],
            "failures": [
                {"port": r.port, "reason": r.reason} for r in self.results if isinstance(r, ProbeFailure)
            ],
            "nodes": {
                node: {**board.as_dict(), "by": self.mapping.how[node]}
                for node, board in self.mapping.assigned.items()
            },
            "problems": self.problems,
        }


def discover(
    operator: Operator, sim: SimRig | None, timeout_s: float, params_files: Sequence[Path] = ()
) -> Discovery:
    """Probe, map, tell the LVDT boards apart by motion when needed, and check ports a params file names."""
    if sim is None:
        ports = candidate_ports()
    else:  # only the simulated rig's boards: a sim run never opens the lab's hardware
        ports = candidate_ports([sim.device_dir], by_id_dir=NOWHERE, dev_dir=NOWHERE)
    if not ports:
        where = sim.device_dir if sim is not None else "/dev/serial/by-id, /dev/ttyUSB*, /dev/ttyACM*"
        raise AccessError(f"no serial port found (looked in {where}): are the boards plugged in?")
    results = probe_ports(ports, timeout_s)
    boards = [r for r in results if isinstance(r, BoardInfo)]
    found = Discovery(results, map_nodes(boards), device_dir=sim.device_dir if sim is not None else None)
    found.problems += [f"{r.port}: {r.reason}" for r in results if isinstance(r, ProbeFailure)]
    if found.mapping.by_motion and not found.mapping.errors:
        try:
            found.mapping.assign_by_motion(_sprung_by_motion(operator, found.mapping.by_motion))
        except ValueError as exc:
            found.problems.append(f"lvdt_base, lvdt_sprung: {exc}")
    found.problems += found.mapping.errors
    found.problems += _configured_port_problems(found, params_files)
    return found


def _sprung_by_motion(operator: Operator, lvdts: list[BoardInfo]) -> str:
    """Watch both unnamed LVDT boards while the operator moves the sprung mass: the one that moved."""
    from airdamper_rig.commissioning.session import BoardSession

    ports = {b.port: b.port for b in lvdts}
    operator.say(f"two LVDT boards without names ({', '.join(ports)}): which one is on the sprung mass?")
    with BoardSession(ports, dict.fromkeys(ports, LVDT_WATCH_RATE_HZ)) as session:
        baseline = {p: _counts(session.collect(p, 1.0, 15.0)) for p in ports}
        marks = {p: session.count(p) for p in ports}
        operator.move_sprung_mass()
        deadline = time.monotonic() + MOTION_TIMEOUT_S
        try:
            while True:
                watched = {p: _counts(session.samples(p, marks[p])) for p in ports}
                try:
                    moved_board(baseline, watched)
                except ValueError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.1)
                    continue
                for p in ports:  # a moment more: the other must not move with it (the base held still)
                    session.wait_device_time(p, 0.5, 10.0)
                return moved_board(baseline, {p: _counts(session.samples(p, marks[p])) for p in ports})
        finally:
            operator.stop_moving()


def _counts(samples: Sequence[Any]) -> list[int]:
    return [int(s.counts) for s in samples]


def _configured_port_problems(found: Discovery, params_files: Sequence[Path]) -> list[str]:
    """A port that a params file gives a node but whose board is of another kind (or not there)."""
    from airdamper_rig.bringup.graph import parameters_set_in

    by_port = {b.port: b for b in found.boards} | {b.device: b for b in found.boards}
    problems = []
    for node, values in parameters_set_in(params_files, ("port",)).items():
        if node not in HARDWARE_NODES:
            continue
        port = str(values["port"])
        board = by_port.get(port)
        if board is not None and board.kind != node_kind(node):
            problems.append(
                f"{node}: its port {port} (in the params) has a {board.kind} board, not {node_kind(node)}"
            )
    return problems


def write_ports_file(path: Path, found: Discovery) -> None:
    """The ports file (atomically: a half-written file never replaces a good one)."""
    extra = {"sim_plant": {"device_dir": str(found.device_dir)}} if found.device_dir is not None else {}
    write_text_atomically(path, ports_document(found.mapping.assigned, extra))
