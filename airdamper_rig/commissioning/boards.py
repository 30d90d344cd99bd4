"""Find the serial boards, ask each who it is (``IDN``), and map the hardware nodes onto them (no ROS).

Ports: ``/dev/serial/by-id/*`` first (stable across reboots and USB order), then ``/dev/ttyUSB*`` and
``/dev/ttyACM*`` that no by-id link names, then any extra directories (the simulated rig's links). Each
port is opened and asked ``IDN`` until it answers; opening an Arduino's port resets it (DTR) and its
bootloader runs for up to about 2 s, so the probe keeps asking (and takes the board's own boot ``IDN``)
for ``timeout_s``. A node is mapped by the board's EEPROM name (its place: ``lvdt_base``, ``pressure`` ...),
else by kind where only one board of that kind is there; two unnamed LVDT boards are told apart by motion
(:func:`moved_board`: the sprung mass is moved by hand and the board whose reading changes is
``lvdt_sprung``).
"""

from __future__ import annotations

import glob
import os
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import serial

from airdamper_rig.devices.driver import BAUDRATE
from airdamper_rig.devices.link import board_idn
from airdamper_rig.devices.protocol import Identify, IdentifyQuery, LineParser, encode

# hardware node -> (the board's place: its EEPROM name and the sim's board name, the board kind)
HARDWARE_NODES: dict[str, tuple[str, str]] = {
    "cam_motor": ("cam_motor", "cam_motor"),
    "lvdt_base": ("lvdt_base", "lvdt"),
    "lvdt_sprung": ("lvdt_sprung", "lvdt"),
    "pressure_controller": ("pressure", "pressure"),
}
BY_ID_DIR = Path("/dev/serial/by-id")
DEV_DIR = Path("/dev")
USB_SERIAL_PATTERNS = ("ttyUSB*", "ttyACM*")
PROBE_TIMEOUT_S = 4.0  # the DTR reset and an old bootloader (2 s) plus a margin
QUERY_PERIOD_S = 0.25
MOTION_COUNTS = 40  # a hand moving the mass moves its core by millimetres; 40 counts = 0.49 mm
MOTION_NOISE_FACTOR = 8.0  # ... and by more than this many times the reading's noise at rest


def node_kind(node: str) -> str:
    return HARDWARE_NODES[node][1]


def node_place(node: str) -> str:
    return HARDWARE_NODES[node][0]


@dataclass(frozen=True)
class BoardInfo:
    """A board that answered: the port it was found on, the device behind it and its IDN."""

    port: str
    device: str
    kind: str
    name: str
    firmware: str
    rate_hz: float

    @property
    def named(self) -> bool:
        """Whether the board carries a name of its own (an EEPROM name); without one it names its kind."""
        return self.name != self.kind

    @property
    def idn(self) -> str:
        """kind,name,firmware: what a calibration records of the board it was made for."""
        return identity_text(self.kind, self.name, self.firmware)

    def as_dict(self) -> dict[str, object]:
        return {
            "port": self.port,
            "device": self.device,
            "kind": self.kind,
            "name": self.name,
            "firmware": self.firmware,
            "rate_hz": self.rate_hz,
        }


def identity_text(kind: str, name: str, firmware: str) -> str:
    return board_idn(Identify(kind, name, firmware, 1.0))


@dataclass(frozen=True)
class ProbeFailure:
    """A port that gave no identity: why, in words."""

    port: str
    reason: str


def candidate_ports(
    extra_dirs: Sequence[Path] = (), *, by_id_dir: Path = BY_ID_DIR, dev_dir: Path = DEV_DIR
) -> list[str]:
    """Serial ports to probe, stable names first: by-id links, then USB serial devices no by-id link names,
    then the entries of ``extra_dirs`` (sorted within each group)."""
    by_id = sorted(str(p) for p in by_id_dir.glob("*")) if by_id_dir.is_dir() else []
    covered = {os.path.realpath(p) for p in by_id}
    usb = sorted(
        path
        for pattern in USB_SERIAL_PATTERNS
        for path in glob.glob(str(dev_dir / pattern))
        if os.path.realpath(path) not in covered
    )
    extra = sorted(str(p) for d in extra_dirs if Path(d).is_dir() for p in Path(d).iterdir())
    return list(dict.fromkeys([*by_id, *usb, *extra]))


def probe_port(
    port: str,
    timeout_s: float = PROBE_TIMEOUT_S,
    *,
    open_port: Callable[..., Any] = serial.serial_for_url,
) -> BoardInfo | ProbeFailure:
    """Open ``port``, ask ``IDN`` every QUERY_PERIOD_S until an identity comes (its boot IDN counts too),
    at most ``timeout_s`` [s]; a ProbeFailure says why not (cannot open, silent, garbage)."""
    try:
        link = open_port(port, baudrate=BAUDRATE, timeout=0.05, write_timeout=0.5, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as exc:
        return ProbeFailure(port, f"cannot open: {exc}")
    parser = LineParser("device")
    received = 0
    try:
        deadline = time.monotonic() + timeout_s
        next_query = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_query:
                link.write(encode(IdentifyQuery()))
                next_query = time.monotonic() + QUERY_PERIOD_S
            data = link.read(4096)
            received += len(data)
            for frame in parser.feed(data):
                if isinstance(frame, Identify):
                    device = os.path.realpath(port) if os.path.exists(port) else port
                    return BoardInfo(
                        port, device, frame.board, frame.name, frame.firmware, frame.sample_rate_hz
                    )
    except (serial.SerialException, OSError) as exc:
        return ProbeFailure(port, f"lost while asking IDN: {exc}")
    finally:
        link.close()
    return ProbeFailure(port, _silence_reason(received, parser, timeout_s))


def _silence_reason(received: int, parser: LineParser[Any], timeout_s: float) -> str:
    if received == 0:
        return f"no answer to IDN in {timeout_s:g} s (not a rig board, or not powered)"
    if parser.frames == 0:
        return (
            f"answers garbage: {received} bytes, no valid frame ({parser.error_count} bad lines; last: "
            f"{parser.last_error or 'no line end'}): wrong baud rate or not a rig board"
        )
    return f"streams {parser.frames} valid frames but never answered IDN in {timeout_s:g} s"


def probe_ports(ports: Sequence[str], timeout_s: float = PROBE_TIMEOUT_S) -> list[BoardInfo | ProbeFailure]:
    """Probe every port at once (each waits out its own reset); results in the order of ``ports``."""
    results: list[BoardInfo | ProbeFailure | None] = [None] * len(ports)

    def one(i: int, port: str) -> None:
        results[i] = probe_port(port, timeout_s)

    threads = [threading.Thread(target=one, args=(i, p), daemon=True) for i, p in enumerate(ports)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout_s + 5.0)
    return [
        r if r is not None else ProbeFailure(p, "probe did not finish")
        for r, p in zip(results, ports, strict=True)
    ]


@dataclass
class NodeMap:
    """Which board each hardware node gets, how it was decided, and what could not be decided."""

    assigned: dict[str, BoardInfo] = field(default_factory=dict)
    how: dict[str, str] = field(default_factory=dict)  # node -> "name" | "kind" | "motion"
    by_motion: list[BoardInfo] = field(default_factory=list)  # two unnamed LVDT boards, for moved_board
    errors: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return not self.errors and not self.by_motion and set(self.assigned) == set(HARDWARE_NODES)

    def assign_by_motion(self, sprung_port: str) -> None:
        """The LVDT board on ``sprung_port`` moved with the sprung mass: it is lvdt_sprung, the other base."""
        boards = {b.port: b for b in self.by_motion}
        if sprung_port not in boards:
            raise ValueError(f"{sprung_port} is not one of the LVDT boards to tell apart")
        (base,) = [b for p, b in boards.items() if p != sprung_port]
        self.assigned["lvdt_sprung"], self.assigned["lvdt_base"] = boards[sprung_port], base
        self.how["lvdt_sprung"] = self.how["lvdt_base"] = "motion"
        self.by_motion = []


def map_nodes(boards: Sequence[BoardInfo]) -> NodeMap:
    """Map HARDWARE_NODES onto boards: by EEPROM name, then by kind where one board of the kind is left for
    one node; two LVDT boards left for both LVDT nodes wait for motion. Errors are one line each."""
    result = NodeMap()
    free = list(boards)
    places = {node_place(node): node for node in HARDWARE_NODES}
    for place, node in places.items():
        claiming = [b for b in free if b.named and b.name in (place, node)]
        if len(claiming) > 1:
            ports = ", ".join(b.port for b in claiming)
            result.errors.append(f"{node}: {len(claiming)} boards are named {place} ({ports}): rename one")
        elif claiming:
            board = claiming[0]
            if board.kind != node_kind(node):
                result.errors.append(
                    f"{node}: the board on {board.port} is named {board.name} but is a {board.kind} board, "
                    f"not {node_kind(node)}"
                )
            else:
                result.assigned[node], result.how[node] = board, "name"
        for board in claiming:
            free.remove(board)
    for kind in dict.fromkeys(node_kind(n) for n in HARDWARE_NODES):
        _map_kind(result, kind, [n for n in HARDWARE_NODES if node_kind(n) == kind], free)
    return result


def _map_kind(result: NodeMap, kind: str, nodes_of_kind: list[str], free: list[BoardInfo]) -> None:
    nodes = [n for n in nodes_of_kind if n not in result.assigned and not _claimed_in_error(result, n)]
    boards = [b for b in free if b.kind == kind]
    if not nodes:
        if boards:
            result.errors.append(
                f"{len(boards)} {kind} board(s) more than the nodes need "
                f"({', '.join(b.port for b in boards)}): unplug the spare or name the boards"
            )
        return
    if len(boards) == len(nodes) == 1:
        result.assigned[nodes[0]], result.how[nodes[0]] = boards[0], "kind"
    elif len(boards) == len(nodes) == 2 and kind == "lvdt":
        result.by_motion = boards
    elif not boards:
        result.errors.append(f"{', '.join(nodes)}: no {kind} board found")
    elif len(boards) < len(nodes):
        result.errors.append(
            f"{', '.join(nodes)}: only {len(boards)} {kind} board found "
            f"({', '.join(b.port for b in boards)}) for {len(nodes)} nodes: is one unplugged or silent?"
        )
    else:
        result.errors.append(
            f"{', '.join(nodes)}: {len(boards)} {kind} boards without a telling name "
            f"({', '.join(b.port for b in boards)}): cannot tell which is which; name them (EEPROM) or "
            "unplug the spare"
        )


def _claimed_in_error(result: NodeMap, node: str) -> bool:
    return any(e.startswith(f"{node}: ") for e in result.errors)


def moved_board(
    baseline: Mapping[str, Sequence[int]],
    watched: Mapping[str, Sequence[int]],
    *,
    min_counts: float = MOTION_COUNTS,
    noise_factor: float = MOTION_NOISE_FACTOR,
) -> str:
    """The one port whose LVDT counts moved during ``watched`` away from their ``baseline`` (at rest): by more
    than ``min_counts`` and ``noise_factor`` times the baseline's std. ValueError (one line) when none or
    more than one moved."""
    moved = [
        port for port in watched if _moved(baseline.get(port, ()), watched[port], min_counts, noise_factor)
    ]
    if len(moved) == 1:
        return moved[0]
    if not moved:
        raise ValueError(
            "neither LVDT board's reading changed: the sprung mass was not moved (by at least "
            f"{min_counts:g} counts, about {min_counts * 12.2e-3:.1f} mm), or a core is not connected"
        )
    raise ValueError(
        f"both LVDT boards' readings changed ({', '.join(moved)}): move only the sprung mass, and keep the "
        "base (cam) still"
    )


def _moved(baseline: Sequence[int], watched: Sequence[int], min_counts: float, noise_factor: float) -> bool:
    if len(baseline) < 2 or not watched:
        return False
    rest = np.asarray(baseline, dtype=float)
    deviation = np.max(np.abs(np.asarray(watched, dtype=float) - np.median(rest)))
    return bool(deviation > max(min_counts, noise_factor * float(rest.std())))


def ports_document(mapping: Mapping[str, BoardInfo], extra: Mapping[str, Mapping[str, object]] = {}) -> str:
    """The ports file: a ros2 params file mapping each node's ``port`` to its board, with the boards' IDNs
    as comments (``extra``: further node sections, e.g. the sim's device_dir)."""
    import yaml

    lines = ["# airdamper boards: each hardware node's port (docs/commissioning.md)"]
    for node, board in mapping.items():
        lines.append(
            f"#   {node:20} {board.port}  ({board.idn}, {board.rate_hz:g} Hz, device {board.device})"
        )
    doc: dict[str, object] = {
        node: {"ros__parameters": {"port": board.port}} for node, board in sorted(mapping.items())
    }
    doc.update({node: {"ros__parameters": dict(values)} for node, values in extra.items()})
    return "\n".join(lines) + "\n" + yaml.safe_dump(doc, sort_keys=False)


def board_table(results: Iterable[BoardInfo | ProbeFailure]) -> str:
    """The table `airdamper boards` prints: port, kind, name, firmware, rate (or why a port gave none)."""
    rows = list(results)
    width = max([len("port"), *(len(r.port) for r in rows)])
    lines = [f"{'port':{width}}  {'kind':10} {'name':14} {'firmware':10} rate"]
    for r in rows:
        if isinstance(r, BoardInfo):
            lines.append(f"{r.port:{width}}  {r.kind:10} {r.name:14} {r.firmware:10} {r.rate_hz:g} Hz")
        else:
            lines.append(f"{r.port:{width}}  -- {r.reason}")
    return "\n".join(lines)
