"""sim_plant as a real process over DDS: /clock, /sim/ground_truth, boards on ptys, faults, backlog hold."""

from __future__ import annotations

import itertools
import math
import subprocess
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import serial
from conftest import CONFIG, VENV_BIN, wait_until

from airdamper_rig.devices.protocol import (
    IdentifyQuery,
    LineParser,
    LvdtSample,
    Ping,
    SetRate,
    SetSpeed,
    SetValve,
    encode,
)
from airdamper_rig.model.sensors import PRESSURE_FAILURES
from airdamper_rig.sim.rig import BOARD_NAMES, LVDT_DROPOUTS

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


def set_param(ros_probe, name: str, value: object, node: str = "/sim_plant"):
    from rclpy.parameter import Parameter

    client = ros_probe.parameter_client(node)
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
        ("integrator:=rk4", "integrator must be one of"),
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


def test_lvdt_rate_changes_over_ros_never_crash_sim_plant(processes, ros_probe, tmp_path: Path) -> None:
    """Issue 14: `ros2 param set /lvdt_sprung sample_rate_hz 1000.0` crashed sim_plant 5 times out of 5.
    The real lvdt_publisher sends RATE to the sim's board at each change; the samples follow every rate."""
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    devices = tmp_path / "devices"
    overlay = tmp_path / "overlay.yaml"
    overlay.write_text(
        f"sim_plant:\n  ros__parameters:\n    device_dir: {devices}\n    real_time_factor: 2.0\n"
        f"lvdt_sprung:\n  ros__parameters:\n    port: {devices / 'lvdt_sprung'}\n"
    )
    tag = f"t{uuid.uuid4().hex[:8]}"  # private topics: another graph on the same domain cannot leak in
    params = ["--params-file", str(CONFIG / "rig.yaml"), "--params-file", str(CONFIG / "sim.yaml")]
    params += ["--params-file", str(overlay), "-r", f"/clock:=/{tag}/clock"]
    params += ["-r", f"/lvdt/sprung:=/{tag}/lvdt/sprung"]
    sprung = ros_probe.collect(f"/{tag}/lvdt/sprung", JointState, 5000)
    clock = ros_probe.collect(f"/{tag}/clock", Clock)
    sim = processes.start("sim_plant", "--ros-args", *params)
    assert wait_until(lambda: (devices / "lvdt_sprung").exists(), 60.0), processes.log("sim_plant")
    processes.start("lvdt_publisher", "--ros-args", *params, "-r", "__node:=lvdt_sprung", name="lvdt")
    # both, each its own discovery: a loaded run once had 200 samples and no /clock yet
    assert wait_until(lambda: len(sprung) > 200 and len(clock) > 0, 60.0), processes.dump_logs()

    def rate_hz_over(plant_seconds: float) -> float:
        """The sample rate [Hz] of the newest ``plant_seconds``, from the spacing of the sim-time stamps: the
        5th percentile of the steps between received samples is one sample period even when the probe or
        the transport lost most of a 2000 Hz stream on a loaded machine (then most steps are multiples of it;
        counting the samples read 256 Hz at 2000 once). NaN with fewer than 20 samples in the window."""
        stamps = np.array([stamp_s(m.header.stamp) for m in list(sprung)])
        recent = stamps[stamps > stamps[-1] - plant_seconds]
        if recent.size < 20:
            return float("nan")
        return 1.0 / float(np.percentile(np.diff(recent), 5))

    for rate in (1000.0, 250.0, 130.0, 2000.0, 1000.0):
        assert set_param(ros_probe, "sample_rate_hz", rate, node="/lvdt_sprung").successful
        start = stamp_s(clock[-1].clock)
        assert wait_until(lambda t=start: stamp_s(clock[-1].clock) > t + 2.5, 60.0), processes.dump_logs()
        assert sim.poll() is None, processes.log("sim_plant")
        assert wait_until(lambda r=rate: abs(rate_hz_over(1.0) / r - 1.0) < 0.02, 30.0), (
            rate,
            rate_hz_over(1.0),
        )
    assert "Traceback" not in processes.log("sim_plant")
    assert processes.stop(sim) == 0


def test_sim_plant_survives_a_parameter_and_host_fuzz_campaign(processes, ros_probe, tmp_path: Path) -> None:
    """A seeded walk over every dynamic parameter of sim_plant (legal and illegal values: the illegal ones
    are refused), every fault parameter, and host commands on every board (RATE inside and outside the
    board's range, SPEED, VALVE, IDN, hosts going away and reconnecting); sim_plant never dies and /clock
    keeps ticking."""
    from rosgraph_msgs.msg import Clock

    devices = tmp_path / "devices"
    sim = processes.start("sim_plant", "--ros-args", "-p", f"device_dir:={devices}", "-p", "seed:=5")
    clock = ros_probe.collect("/clock", Clock)
    assert wait_until(lambda: len(clock) > 10, 60.0), processes.log("sim_plant")
    rng = np.random.default_rng(14)
    hosts: dict[str, serial.Serial | None] = dict.fromkeys(BOARD_NAMES)

    def host(board: str) -> serial.Serial:
        if hosts[board] is None:
            hosts[board] = serial.serial_for_url(str(devices / board), timeout=0)
        return hosts[board]

    def pick(values: list) -> object:
        return values[int(rng.integers(len(values)))]

    legal = {
        "real_time_factor": lambda: float(10 ** rng.uniform(-2, 2)),
        "publish_clock": lambda: bool(rng.integers(2)),
        "clock_rate_hz": lambda: float(rng.uniform(1.0, 1000.0)),
        "max_backlog_lines": lambda: int(rng.integers(10, 10001)),
        "fault_lvdt_dropout": lambda: pick(list(LVDT_DROPOUTS)),
        "fault_valve_stuck": lambda: bool(rng.integers(2)),
        "fault_pressure_sensor": lambda: pick(list(PRESSURE_FAILURES)),
        "fault_serial_garbage": lambda: pick(["", "all", "lvdt_base", "lvdt_sprung,pressure", "cam_motor"]),
        "fault_motor_stall": lambda: bool(rng.integers(2)),
    }
    illegal = [
        ("real_time_factor", 0.0),
        ("real_time_factor", math.inf),
        ("clock_rate_hz", 5000.0),
        ("max_backlog_lines", 1),
        ("fault_lvdt_dropout", "left"),
        ("fault_pressure_sensor", "melted"),
        ("fault_serial_garbage", "toaster"),
        ("seed", 7),
    ]
    commands = [
        lambda: SetRate(float(10 ** rng.uniform(-1, math.log10(5000.0)))),  # NAK outside 1-2000 Hz
        lambda: SetSpeed(float(rng.uniform(0.0, 20.0))),
        lambda: SetValve(float(rng.uniform(-1.0, 1.0))),
        lambda: IdentifyQuery(),
        lambda: Ping(),
    ]
    for i in range(120):
        roll = rng.uniform()
        if roll < 0.35:
            name = pick(list(legal))
            result = set_param(ros_probe, name, legal[name]())
            assert result.successful, (name, result.reason)
        elif roll < 0.45:
            name, value = pick(illegal)
            assert not set_param(ros_probe, name, value).successful, (name, value)
        elif roll < 0.9:
            board = pick(list(BOARD_NAMES))
            try:
                host(board).write(encode(pick(commands)()))
                host(board).read(65536)
            except (OSError, serial.SerialException):
                hosts[board] = None
        else:  # a host goes away (its driver restarts) and comes back on its next command
            board = pick(list(BOARD_NAMES))
            if hosts[board] is not None:
                hosts[board].close()
                hosts[board] = None
        time.sleep(0.05)
        assert sim.poll() is None, f"sim_plant died after action {i}:\n{processes.log('sim_plant')}"
    for port in hosts.values():
        if port is not None:
            port.close()
    assert set_param(ros_probe, "publish_clock", True).successful
    assert set_param(ros_probe, "real_time_factor", 1.0).successful
    assert set_param(ros_probe, "fault_lvdt_dropout", "").successful
    last = stamp_s(clock[-1].clock)
    assert wait_until(lambda: stamp_s(clock[-1].clock) > last + 0.5, 30.0), processes.log("sim_plant")
    assert "Traceback" not in processes.log("sim_plant")
    assert processes.stop(sim) == 0
