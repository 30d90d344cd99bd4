"""sim_plant as a real process over DDS: /clock, /sim/ground_truth, boards on ptys, faults, backlog hold."""

from __future__ import annotations

import itertools
import subprocess
import time
from pathlib import Path

import pytest
import serial
from conftest import VENV_BIN, wait_until

from airdamper_rig.devices.protocol import LineParser, LvdtSample, Ping, encode

pytestmark = pytest.mark.integration


def stamp_s(stamp: object) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def read_frames(port: serial.Serial, parser: LineParser, seconds: float) -> list[object]:
    frames: list[object] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        frames += parser.feed(port.read(65536))
        time.sleep(0.02)
    return frames


def set_param(ros_probe, name: str, value: object):
    from rclpy.parameter import Parameter

    client = ros_probe.parameter_client("/sim_plant")
    assert client.wait_for_services(timeout_sec=20.0)
    return ros_probe.call(client.set_parameters([Parameter(name, value=value)]), 20.0).results[0]


def test_sim_plant_publishes_clock_truth_and_serves_boards(processes, ros_probe, tmp_path: Path) -> None:
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    devices = tmp_path / "devices"
    proc = processes.start("sim_plant", "--ros-args", "-p", f"device_dir:={devices}", "-p", "seed:=4")
    clocks = ros_probe.collect("/clock", Clock)
    truths = ros_probe.collect("/sim/ground_truth", JointState)
    assert wait_until(lambda: len(clocks) > 50 and len(truths) > 20, 60.0), processes.log("sim_plant")
    times = [stamp_s(c.clock) for c in list(clocks)]
    assert all(b > a for a, b in itertools.pairwise(times))
    last = truths[-1]
    assert list(last.name[:3]) == ["base", "sprung_mass", "cam"]
    assert "operating_pressure" in last.name
    assert last.position[list(last.name).index("operating_pressure")] == pytest.approx(2.0e5, rel=1e-3)
    assert sorted(p.name for p in devices.iterdir()) == ["cam_motor", "lvdt_base", "lvdt_sprung", "pressure"]

    port = serial.serial_for_url(str(devices / "lvdt_base"), timeout=0)
    parser = LineParser("device")
    port.write(encode(Ping()))
    frames = [f for f in read_frames(port, parser, 2.0) if isinstance(f, LvdtSample)]
    assert len(frames) > 100
    seqs = [f.seq for f in frames[-50:]]
    assert seqs == list(range(seqs[0], seqs[0] + 50))

    refused = set_param(ros_probe, "fault_lvdt_dropout", "left")
    assert not refused.successful and "lvdt_dropout" in refused.reason
    refused = set_param(ros_probe, "model", "paper")
    assert not refused.successful
    assert not set_param(ros_probe, "real_time_factor", 0.0).successful  # outside (0.01, 1000)
    assert not set_param(ros_probe, "real_time_factor", float("nan")).successful
    assert set_param(ros_probe, "real_time_factor", 2.0).successful
    accepted = set_param(ros_probe, "fault_lvdt_dropout", "base")
    assert accepted.successful
    read_frames(port, parser, 1.0)  # drain what was in flight
    port.write(encode(Ping()))
    silent = [f for f in read_frames(port, parser, 1.5) if isinstance(f, LvdtSample)]
    assert len(silent) <= 5
    assert set_param(ros_probe, "fault_lvdt_dropout", "").successful
    port.write(encode(Ping()))
    assert any(isinstance(f, LvdtSample) for f in read_frames(port, parser, 1.5))
    port.close()

    assert processes.stop(proc) == 0
    assert list(devices.iterdir()) == []


def test_sim_plant_holds_while_a_connected_host_does_not_read(processes, ros_probe, tmp_path: Path) -> None:
    from rosgraph_msgs.msg import Clock

    devices = tmp_path / "devices"
    processes.start(
        "sim_plant", "--ros-args", "-p", f"device_dir:={devices}", "-p", "max_backlog_lines:=200",
        "-p", "real_time_factor:=4.0",
    )  # fmt: skip
    clocks = ros_probe.collect("/clock", Clock)
    assert wait_until(lambda: len(clocks) > 10, 60.0), processes.log("sim_plant")
    port = serial.serial_for_url(str(devices / "lvdt_sprung"), timeout=0)
    port.reset_input_buffer()

    def ping_without_reading(seconds: float) -> None:  # connected (watchdog 1 s), never reading
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            port.write(encode(Ping()))
            time.sleep(0.25)

    ping_without_reading(4.0)
    held_at = stamp_s(clocks[-1].clock)
    ping_without_reading(1.5)
    assert stamp_s(clocks[-1].clock) - held_at < 0.05
    parser = LineParser("device")
    frames = []
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and stamp_s(clocks[-1].clock) - held_at < 1.0:
        frames += parser.feed(port.read(65536))
        port.write(encode(Ping()))
        time.sleep(0.02)
    assert stamp_s(clocks[-1].clock) - held_at >= 1.0
    samples = [f for f in frames if isinstance(f, LvdtSample)]
    gaps = [(b.seq - a.seq) % 65536 for a, b in itertools.pairwise(samples)]
    assert samples and set(gaps) == {1}  # nothing was dropped while the plant was held
    port.close()


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("model:=maxwell", "model must be one of"),
        ("fault_serial_garbage:=toaster", "unknown board"),
        ("device_dir:=/proc/no_such_dir", "cannot create the board links"),
    ],
)
def test_sim_plant_bad_parameter_is_a_clear_error(ros_domain: int, override: str, message: str) -> None:
    result = subprocess.run(
        [str(VENV_BIN / "sim_plant"), "--ros-args", "-p", override],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr
