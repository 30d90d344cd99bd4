"""The commissioning verbs as processes against one running sim_plant (real ptys, real DDS): `airdamper check`
passes the healthy rig and FAILs a board on the wrong port naming its part; bad input gets one clear line,
the rig ends safe and nothing already written is lost (a mistyped gauge point, a port that answers garbage, a
missing board, Ctrl-C in the middle of the valve test)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from conftest import (
    CONFIG,
    SIM_REAL_TIME_FACTOR,
    VENV_BIN,
    NodeProcesses,
    diagnostic_level,
    random_domain_id,
    release_domain_id,
    stop_process,
    wait_until,
)
from diagnostic_msgs.msg import DiagnosticArray

from airdamper_rig.contract import GROUND_TRUTH_NAMES
from airdamper_rig.rosclient import RosClient
from airdamper_rig.runfolder import utc_now

pytestmark = pytest.mark.integration
BOARDS = {"cam_motor": "cam_motor", "lvdt_base": "lvdt_base", "lvdt_sprung": "lvdt_sprung",
          "pressure_controller": "pressure"}  # fmt: skip


class Rig:
    """sim_plant at SIM_REAL_TIME_FACTOR (the verbs talk to the boards in device time) in its own ROS domain;
    its board links in ``devices``."""

    def __init__(self, folder: Path, devices: Path, process: subprocess.Popen) -> None:
        self.folder, self.devices, self.process = folder, devices, process

    def airdamper(
        self, *args: str, stdin: str | None = None, timeout_s: float = 240.0
    ) -> subprocess.CompletedProcess:
        return subprocess.run(
            [str(VENV_BIN / "airdamper"), *args],
            input=stdin,
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )

    def ports_file(self, name: str, ports: dict[str, str]) -> Path:
        path = self.folder / name
        path.write_text(yaml.safe_dump({n: {"ros__parameters": {"port": p}} for n, p in ports.items()}))
        return path

    def links(self) -> dict[str, str]:
        return {node: str(self.devices / board) for node, board in BOARDS.items()}


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    domain = random_domain_id()
    folder = tmp_path_factory.mktemp("rig")
    devices = folder / "devices"
    with pytest.MonkeyPatch.context() as env:
        env.setenv("ROS_DOMAIN_ID", str(domain))
        env.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        env.setenv("PYTHONUNBUFFERED", "1")
        log = open(folder / "sim_plant.log", "wb")  # noqa: SIM115 - closed below
        process = subprocess.Popen(
            [str(VENV_BIN / "sim_plant"), "--ros-args", "-p", f"device_dir:={devices}",
             "-p", f"real_time_factor:={SIM_REAL_TIME_FACTOR}", "-p", "seed:=5"],
            stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy(), start_new_session=True,
        )  # fmt: skip
        try:
            assert wait_until(lambda: devices.is_dir() and len(list(devices.iterdir())) >= 4, 60.0)
            yield Rig(folder, devices, process)
        finally:
            stop_process(process)
            log.close()
            release_domain_id(domain)


def test_check_passes_the_healthy_rig_and_fails_a_board_on_the_wrong_port(rig: Rig) -> None:
    done = rig.airdamper("check", "--sim", "--json")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = json.loads(done.stdout)
    assert report["passed"] and {r["part"] for r in report["results"]} == {"board", "lvdt", "valve", "cam",
                                                                               "pressure"}  # fmt: skip
    swapped = rig.links()
    swapped["lvdt_base"], swapped["cam_motor"] = swapped["cam_motor"], swapped["lvdt_base"]
    done = rig.airdamper("check", "--sim", "--params", str(rig.ports_file("swapped.yaml", swapped)))
    assert done.returncode == 1, done.stdout[-3000:]
    fails = [line for line in done.stdout.splitlines() if line.startswith("FAIL")]
    assert fails and all(line.split()[1] == "board" for line in fails), done.stdout
    assert any("answers as a cam_motor board" in line and "lvdt_base" in line for line in fails)
    assert done.stdout.splitlines()[-1].endswith("FAIL")  # the summary: "n PASS, n WARN, n FAIL"


def test_a_mistyped_gauge_point_is_one_line_and_the_calibration_file_is_kept(rig: Rig) -> None:
    calibration = rig.folder / "calibration.yaml"
    calibration.write_text("lvdt_base:\n  ros__parameters:\n    offset_m: 0.000123\n")
    before = calibration.read_text()
    # Enter at -5, 0 and 5 mm, then "3" typed for the 2.5 mm check block
    done = rig.airdamper(
        "calibrate", "lvdt", "lvdt_base", "--sim", "--file", str(calibration), stdin="\n\n\n3\n"
    )
    assert done.returncode == 1, done.stderr[-3000:]
    errors = [line for line in done.stderr.splitlines() if line.startswith("airdamper calibrate:")]
    assert len(errors) == 1 and re.search(r"the point at 3 mm is 0\.[45]\d* mm off the line", errors[0])
    assert "Nothing written" in errors[0]
    assert calibration.read_text() == before
    with RosClient("test_fixtures") as client:  # the gauge block is off again
        assert client.dump_parameters("/sim_plant", timeout_s=20.0)["fixture_lvdt_base_clamped"] is False
    done = rig.airdamper("calibrate", "pressure", "--sim", "--yes", "--file", str(calibration))
    assert done.returncode == 0, done.stderr[-3000:]
    written = yaml.safe_load(calibration.read_text())
    assert written["lvdt_base"]["ros__parameters"]["offset_m"] == 0.000123  # the other node's section kept
    assert written["pressure_controller"]["ros__parameters"]["zero_pa"] == pytest.approx(125e3, abs=1000)


def _garbage(path: Path, stop: threading.Event) -> None:
    """A pty link at ``path`` that sends random bytes: a device at the wrong baud rate."""
    master, slave = os.openpty()
    path.symlink_to(os.ttyname(slave))
    try:
        while not stop.wait(0.01):
            os.write(master, os.urandom(64))
    finally:
        path.unlink()
        os.close(master)
        os.close(slave)


def test_a_garbage_port_and_a_missing_board_are_one_line_each(rig: Rig) -> None:
    stop = threading.Event()
    noise = threading.Thread(target=_garbage, args=(rig.devices / "ttyUSB9", stop), daemon=True)
    noise.start()
    ports = rig.folder / "ports.yaml"
    try:
        assert wait_until(lambda: (rig.devices / "ttyUSB9").exists(), 5.0)
        done = rig.airdamper("boards", "--sim", "--write", str(ports), "--timeout", "2")
        assert done.returncode == 1
        lines = [line for line in done.stderr.splitlines() if line.startswith("airdamper boards:")]
        assert len(lines) == 1 and "ttyUSB9: answers garbage" in lines[0], done.stderr
        assert yaml.safe_load(ports.read_text())["lvdt_sprung"]["ros__parameters"]["port"].endswith(
            "lvdt_sprung"
        )
    finally:
        stop.set()
        noise.join(5)
    before = ports.read_text()
    hidden = rig.folder / "hidden_lvdt_base"
    os.rename(rig.devices / "lvdt_base", hidden)  # unplugged
    try:
        done = rig.airdamper("boards", "--sim", "--write", str(ports), "--timeout", "2")
    finally:
        os.rename(hidden, rig.devices / "lvdt_base")
    assert done.returncode == 1
    assert "airdamper boards: lvdt_base: no lvdt board found" in done.stderr
    assert "not written" in done.stderr and ports.read_text() == before


def test_ctrl_c_in_the_valve_test_leaves_the_valve_closed(rig: Rig) -> None:
    proc = subprocess.Popen(
        [str(VENV_BIN / "airdamper"), "check", "--sim"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        for line in proc.stdout:  # type: ignore[union-attr]
            if "fill pulse" in line:  # the vent that follows has the valve open
                break
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted; every board sent STOP (cam stopped, valve closed)" in err
    from sensor_msgs.msg import JointState

    valve = GROUND_TRUTH_NAMES.index("valve_opening")
    seen: list[float] = []
    with RosClient("test_valve") as client:
        client.subscribe("/sim/ground_truth", JointState, lambda m: seen.append(m.position[valve]))
        assert wait_until(lambda: len(seen) > 20, 20.0)
    assert seen[-1] == 0.0


def test_ctrl_c_in_commission_marks_the_step_and_keeps_what_is_done(rig: Rig) -> None:
    folder = rig.folder / "commission"
    command = [str(VENV_BIN / "airdamper"), "commission", str(folder), "--sim", "--yes"]
    proc = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    try:
        for line in proc.stdout:  # type: ignore[union-attr]
            if line.startswith("PASS board    cam_motor rate"):  # the check is streaming
                break
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out
    assert "interrupted in check" in out and "run the same command again to resume" in out
    state = json.loads((folder / "commission.json").read_text())["steps"]
    assert state["boards"]["status"] == "done" and state["check"]["status"] == "interrupted"
    ports = yaml.safe_load((folder / "ports.yaml").read_text())
    assert ports["lvdt_sprung"]["ros__parameters"]["port"] == str(rig.devices / "lvdt_sprung")
    assert json.loads((folder / "run.json").read_text())["exit_status"] == 130


def test_a_stale_or_foreign_calibration_is_a_warn_on_diagnostics(rig: Rig) -> None:
    """The LVDT nodes on the running sim, lvdt_base with a calibration made for another board, lvdt_sprung
    with one older than calibration_max_age_days: each says so as a WARN on /diagnostics."""
    sections = {
        "lvdt_base": {"calibration.date": utc_now(), "calibration.board": "lvdt,lvdt_sprung,avr-1.0"},
        "lvdt_sprung": {"calibration.date": "2020-01-01T00:00:00Z"},
    }
    params = rig.folder / "stale_calibration.yaml"
    doc = {n: {"ros__parameters": {"port": str(rig.devices / n), **values}} for n, values in sections.items()}
    params.write_text(yaml.safe_dump(doc))
    nodes = NodeProcesses(rig.folder)
    latest: dict[str, tuple[int, str, dict[str, str]]] = {}

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for s in msg.status:
            latest[s.name.lstrip("/")] = (diagnostic_level(s), s.message, {v.key: v.value for v in s.values})

    def warned() -> bool:  # WARN (1), for the calibration
        return all(
            n in latest and latest[n][0] == 1 and latest[n][1].startswith("calibration") for n in sections
        )

    try:
        for node in sections:
            nodes.start("lvdt_publisher", "--ros-args", "--params-file", str(CONFIG / "rig.yaml"),
                        "--params-file", str(CONFIG / "sim.yaml"),  # sim time: the plant runs faster
                        "--params-file", str(params), "-r", f"__node:={node}", name=node)  # fmt: skip
        with RosClient("test_diagnostics") as client:
            client.subscribe("/diagnostics", DiagnosticArray, on_diagnostics)
            assert wait_until(warned, 60.0), (latest, nodes.dump_logs())
    finally:
        nodes.stop_all()
    _, message, _ = latest["lvdt_base"]
    assert message.startswith("calibration made for board lvdt,lvdt_sprung,avr-1.0, this port has lvdt,")
    _, message, values = latest["lvdt_sprung"]
    assert re.match(
        r"calibration of 2020-01-01 is \d+ days old \(more than calibration_max_age_days = 365", message
    )
    assert values["calibration_date"] == "2020-01-01T00:00:00Z"
