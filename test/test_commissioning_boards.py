"""Finding the boards and mapping the nodes onto them (commissioning/boards.py): ports in their stable
order, IDN probes of emulated boards on ptys (a silent port, a garbage port, a board that boots late),
the mapping by name and by kind with its one-line errors, and the motion test that tells two unnamed
LVDT boards apart."""

from __future__ import annotations

import os
import random
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import BoardPlant

from airdamper_rig.commissioning.boards import (
    BoardInfo,
    ProbeFailure,
    candidate_ports,
    map_nodes,
    moved_board,
    ports_document,
    probe_ports,
)
from airdamper_rig.devices.emulators import CamMotorBoard, LvdtBoard, PressureBoard


def board(port: str, kind: str, name: str | None = None) -> BoardInfo:
    return BoardInfo(port, port, kind, name or kind, "emu-1.0", 100.0)


def test_by_id_links_come_first_and_hide_the_devices_they_name(tmp_path: Path) -> None:
    dev, by_id, sim = tmp_path / "dev", tmp_path / "by-id", tmp_path / "sim"
    for d in (dev, by_id, sim):
        d.mkdir()
    for name in ("ttyUSB0", "ttyUSB1", "ttyACM0", "ttyS0"):
        (dev / name).touch()
    (by_id / "usb-Arduino_Uno_7573-if00").symlink_to(dev / "ttyACM0")
    (by_id / "usb-FTDI_FT232R_A90-if00").symlink_to(dev / "ttyUSB1")
    (sim / "ttyUSB3").touch()
    ports = candidate_ports([sim], by_id_dir=by_id, dev_dir=dev)
    assert ports == [
        str(by_id / "usb-Arduino_Uno_7573-if00"),
        str(by_id / "usb-FTDI_FT232R_A90-if00"),
        str(dev / "ttyUSB0"),  # no by-id link names it
        str(sim / "ttyUSB3"),
    ]
    assert candidate_ports(by_id_dir=tmp_path / "none", dev_dir=tmp_path / "none") == []


def _quiet(board: object, t_s: float, dt_s: float) -> None:
    board.emit(t_s, 0.0)  # type: ignore[attr-defined]


@pytest.fixture
def plants(tmp_path: Path) -> Iterator[list[BoardPlant]]:
    made: list[BoardPlant] = []
    yield made
    for plant in made:
        plant.close()


def test_probes_find_every_kind_and_say_why_a_port_gave_no_identity(tmp_path: Path, plants: list) -> None:
    plants += [
        BoardPlant(LvdtBoard("lvdt_sprung", link_path=tmp_path / "a"), _quiet),
        BoardPlant(
            CamMotorBoard("cam_motor", link_path=tmp_path / "b"), lambda b, t, dt: b.emit(t, 0.0, 0.0)
        ),
        BoardPlant(PressureBoard("pressure", link_path=tmp_path / "c"), lambda b, t, dt: b.emit(t, 2e5)),
    ]
    garbage = BoardPlant(LvdtBoard("lvdt", link_path=tmp_path / "d"), _quiet)
    garbage.board.inject_fault("garbage", probability=1.0, length=60)
    garbage.board.inject_fault("bad_checksum", probability=1.0)  # nothing valid at all: a wrong baud rate
    silent = BoardPlant(LvdtBoard("lvdt", link_path=tmp_path / "e"), _quiet)
    silent.board.inject_fault("silence")
    plants += [garbage, silent]
    results = probe_ports([str(tmp_path / n) for n in "abcde"], timeout_s=1.5)
    found = {Path(r.port).name: r for r in results}
    assert isinstance(found["a"], BoardInfo) and (found["a"].kind, found["a"].name) == ("lvdt", "lvdt_sprung")
    assert found["a"].device == os.path.realpath(tmp_path / "a") and found["a"].named
    assert isinstance(found["b"], BoardInfo) and found["b"].kind == "cam_motor" and not found["b"].named
    assert isinstance(found["c"], BoardInfo) and found["c"].rate_hz == 100.0
    assert isinstance(found["d"], ProbeFailure) and found["d"].reason.startswith("answers garbage")
    assert isinstance(found["e"], ProbeFailure) and found["e"].reason.startswith("no answer to IDN in 1.5 s")
    missing = probe_ports([str(tmp_path / "nothing")], timeout_s=0.5)[0]
    assert isinstance(missing, ProbeFailure) and missing.reason.startswith("cannot open")


def test_a_board_that_boots_after_the_port_opened_is_found(tmp_path: Path, plants: list) -> None:
    """An Arduino resets when its port opens: it ignores the first IDN queries, then announces itself."""
    plant = BoardPlant(PressureBoard("pressure", link_path=tmp_path / "p"), lambda b, t, dt: b.emit(t, 1e5))
    plant.board.inject_fault("silence")
    plants.append(plant)

    def boot() -> None:
        time.sleep(1.2)
        with plant.lock:
            plant.board.clear_faults()

    threading.Thread(target=boot, daemon=True).start()
    (result,) = probe_ports([str(tmp_path / "p")], timeout_s=4.0)
    assert isinstance(result, BoardInfo) and result.kind == "pressure"


def test_named_boards_map_by_name_in_any_order() -> None:
    boards = [
        board("/p3", "lvdt", "lvdt_sprung"),
        board("/p0", "pressure", "pressure"),
        board("/p2", "lvdt", "lvdt_base"),
        board("/p1", "cam_motor"),
    ]
    for _ in range(5):
        random.shuffle(boards)
        mapping = map_nodes(boards)
        assert mapping.complete, mapping.errors
        assert {n: b.port for n, b in mapping.assigned.items()} == {
            "lvdt_base": "/p2", "lvdt_sprung": "/p3", "cam_motor": "/p1", "pressure_controller": "/p0"
        }  # fmt: skip
        assert mapping.how["lvdt_base"] == "name" and mapping.how["cam_motor"] == "kind"


def test_two_unnamed_lvdt_boards_wait_for_the_motion_test() -> None:
    boards = [board("/a", "lvdt"), board("/b", "lvdt"), board("/c", "cam_motor"), board("/d", "pressure")]
    mapping = map_nodes(boards)
    assert not mapping.errors and not mapping.complete
    assert {b.port for b in mapping.by_motion} == {"/a", "/b"}
    mapping.assign_by_motion("/b")
    assert mapping.complete
    assert (mapping.assigned["lvdt_sprung"].port, mapping.assigned["lvdt_base"].port) == ("/b", "/a")
    assert mapping.how["lvdt_base"] == "motion"
    with pytest.raises(ValueError):
        map_nodes(boards).assign_by_motion("/c")


def test_one_named_lvdt_board_leaves_the_other_to_its_kind() -> None:
    mapping = map_nodes(
        [
            board("/a", "lvdt"),
            board("/b", "lvdt", "lvdt_base"),
            board("/c", "cam_motor"),
            board("/d", "pressure"),
        ]
    )
    assert mapping.complete and mapping.assigned["lvdt_sprung"].port == "/a"


@pytest.mark.parametrize(
    ("boards", "expected"),
    [
        (  # a wrong kind on a named board
            [board("/a", "pressure", "lvdt_base"), board("/b", "lvdt"), board("/c", "cam_motor")],
            ["lvdt_base: the board on /a is named lvdt_base but is a pressure board, not lvdt",
             "pressure_controller: no pressure board found"],
        ),
        (  # two boards claim one place
            [board("/a", "lvdt", "lvdt_base"), board("/b", "lvdt", "lvdt_base"), board("/c", "cam_motor"),
             board("/d", "pressure")],
            ["lvdt_base: 2 boards are named lvdt_base (/a, /b): rename one",
             "lvdt_sprung: no lvdt board found"],
        ),
        (  # a missing board
            [board("/a", "lvdt"), board("/c", "cam_motor"), board("/d", "pressure")],
            ["lvdt_base, lvdt_sprung: only 1 lvdt board found (/a) for 2 nodes: is one unplugged or "
             "silent?"],
        ),
        (  # a spare
            [board("/a", "lvdt"), board("/b", "lvdt"), board("/e", "lvdt"),
             board("/c", "cam_motor"), board("/d", "pressure")],
            ["lvdt_base, lvdt_sprung: 3 lvdt boards without a telling name (/a, /b, /e): cannot tell which "
             "is which; name them (EEPROM) or unplug the spare"],
        ),
        (  # two pressure boards
            [board("/a", "lvdt", "lvdt_base"), board("/b", "lvdt", "lvdt_sprung"), board("/c", "cam_motor"),
             board("/d", "pressure"), board("/e", "pressure")],
            ["pressure_controller: 2 pressure boards without a telling name (/d, /e): cannot tell which is "
             "which; name them (EEPROM) or unplug the spare"],
        ),
    ],
)  # fmt: skip
def test_ambiguity_and_wrong_kinds_are_one_line_each(boards: list[BoardInfo], expected: list[str]) -> None:
    mapping = map_nodes(boards)
    assert mapping.errors == expected
    assert not mapping.complete


def test_the_board_that_moved_is_the_sprung_one() -> None:
    rng = random.Random(4)
    rest = {p: [round(rng.gauss(c, 0.6)) for _ in range(250)] for p, c in (("/a", 12), ("/b", -40))}
    still = {p: [round(rng.gauss(v[0], 0.6)) for _ in range(100)] for p, v in rest.items()}
    hand = dict(still, **{"/b": [-40 + min(i, 330) for i in range(0, 400, 4)]})
    assert moved_board(rest, hand) == "/b"
    with pytest.raises(ValueError, match="neither LVDT board's reading changed"):
        moved_board(rest, still)
    both = dict(hand, **{"/a": [12 + i for i in range(0, 200, 2)]})
    with pytest.raises(ValueError, match=r"both LVDT boards' readings changed \(/a, /b\)"):
        moved_board(rest, both)
    noisy = {"/a": [rng.choice((-60, 60)) for _ in range(250)], "/b": rest["/b"]}  # noise beyond 40 counts
    assert moved_board(noisy, dict(hand, **{"/a": noisy["/a"][:100]})) == "/b"


def test_the_ports_file_is_a_params_file_with_the_boards_as_comments() -> None:
    import yaml

    text = ports_document(
        {"lvdt_base": board("/dev/serial/by-id/x", "lvdt"), "cam_motor": board("/y", "cam_motor")},
        {"sim_plant": {"device_dir": "/tmp/d"}},
    )
    assert "# " in text and "lvdt,lvdt,emu-1.0" in text
    assert yaml.safe_load(text) == {
        "cam_motor": {"ros__parameters": {"port": "/y"}},
        "lvdt_base": {"ros__parameters": {"port": "/dev/serial/by-id/x"}},
        "sim_plant": {"ros__parameters": {"device_dir": "/tmp/d"}},
    }
