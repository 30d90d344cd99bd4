"""bag_recorder and `airdamper bag play` as real processes over DDS (random ROS_DOMAIN_ID)."""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import VENV_BIN, wait_until
from rosbags.rosbag2 import Reader

from airdamper_rig.bag.synthetic import qos
from airdamper_rig.bag.types import typestore
from airdamper_rig.cdr import decode_joint_states, encode_joint_states

pytestmark = pytest.mark.integration
JS = "sensor_msgs/msg/JointState"


def _publish_until(pub, node, stop: callable, rate_hz: float, max_n: int, first: int = 0) -> list[float]:
    """Publish JointState i (position = first + i) at rate_hz until stop(); returns each one's time."""
    from sensor_msgs.msg import JointState

    sent: list[float] = []
    t0 = time.monotonic()
    for i in range(max_n):
        if stop():
            break
        msg = JointState(name=["base"], position=[float(first + i)])
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)
        sent.append(time.monotonic())
        time.sleep(max(0.0, t0 + (i + 1) / rate_hz - time.monotonic()))
    return sent


def _bag_positions(bag: Path) -> np.ndarray:
    with Reader(bag) as reader:
        raw = [bytes(d) for c, _, d in reader.messages() if c.topic == "/lvdt/base"]
    return decode_joint_states(raw).position


def _info(bag: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(VENV_BIN / "airdamper"), "bag", "info", str(bag)], capture_output=True, text=True, timeout=60
    )


def _recorded_count(bag: Path) -> int:
    """/lvdt/base messages readable in a bag that may still be recording (0 while it is not readable)."""
    try:
        return int(_bag_positions(bag).size)
    except Exception:
        return 0


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_sigkill_leaves_a_readable_bag_losing_at_most_a_second(
    processes, ros_probe, tmp_path, storage
) -> None:
    from sensor_msgs.msg import JointState

    bag = tmp_path / "killed"
    if storage == "mcap":  # the CLI verb runs the same node
        proc = processes.start("airdamper", "bag", "record", "-o", str(bag), "/lvdt/base", name="recorder")
    else:
        proc = processes.start(
            "bag_recorder", "--ros-args", "-p", f"output:={bag}", "-p", "topics:=[/lvdt/base]",
            "-p", "storage:=sqlite3", name="recorder",
        )  # fmt: skip
    pub = ros_probe.node.create_publisher(JointState, "/lvdt/base", 1000)
    assert wait_until(lambda: pub.get_subscription_count() > 0, 60), processes.log("recorder")
    # phase 1: 3 s of samples, then 2 s of quiet (older than a second at the kill, so they must all be there)
    deadline = time.monotonic() + 3.0
    first = _publish_until(pub, ros_probe.node, lambda: time.monotonic() > deadline, 200.0, 100_000)
    time.sleep(2.0)
    # phase 2: kill mid-stream, while the recorder is receiving and writing
    start = time.monotonic()
    stop = threading.Event()
    publisher = threading.Thread(
        target=_publish_until, args=(pub, ros_probe.node, stop.is_set, 200.0, 100_000, 10**6), daemon=True
    )
    publisher.start()
    time.sleep(1.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(10)
    stop.set()
    publisher.join(10)
    assert time.monotonic() - start < 30
    info = _info(bag)
    assert info.returncode == 0 and "/lvdt/base" in info.stdout and storage in info.stdout, info.stderr
    got = _bag_positions(bag).astype(int)
    phase1 = got[got < len(first)]
    assert phase1.size and np.array_equal(phase1, np.arange(phase1[0], len(first))), "phase 1 incomplete"
    assert phase1[0] < 200, "the recorder missed the first second of phase 1"
    phase2 = got[got >= 10**6]  # numbered from 1e6: what reached the disk is a gapless run
    assert np.array_equal(got, np.concatenate([phase1, phase2]))
    assert phase2.size == 0 or np.array_equal(phase2, np.arange(phase2[0], phase2[0] + phase2.size))


def test_sigint_closes_the_bag_with_qos_and_sim_time_stamps(processes, ros_probe, tmp_path) -> None:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    bag = tmp_path / "clean"
    proc = processes.start(
        "airdamper", "bag", "record", "-o", str(bag), "-a", "--storage", "sqlite3", "--use-sim-time",
        name="recorder",
    )  # fmt: skip
    clock = ros_probe.node.create_publisher(Clock, "/clock", 10)
    best_effort = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
    pub = ros_probe.node.create_publisher(JointState, "/lvdt/base", best_effort)
    assert wait_until(lambda: pub.get_subscription_count() > 0 and clock.get_subscription_count() > 0, 60)
    sim_t = 5000.0
    for i in range(100):
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = int(sim_t), int((sim_t % 1) * 1e9)
        clock.publish(msg)
        time.sleep(0.01)
        pub.publish(JointState(name=["base"], position=[float(i)]))
        sim_t += 0.01
    # the recorder makes the bag readable every flush: wait (bounded) until all 100 are on disk; best effort
    # on a loaded machine may drop a few, which the count below allows
    wait_until(lambda: _recorded_count(bag) >= 100, 10.0)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(30) == 0, processes.log("recorder")
    with Reader(bag) as reader:
        (conn,) = [c for c in reader.connections if c.topic == "/lvdt/base"]
        assert conn.msgtype == JS
        assert conn.ext.offered_qos_profiles[0].reliability.name == "BEST_EFFORT"
        stamps = [t for c, t, _ in reader.messages([conn])]
    assert len(stamps) >= 50  # best effort on a loaded machine may drop a few
    assert stamps[0] >= 4999.0e9 and stamps[-1] <= 5002.0e9, "not stamped with /clock time"
    assert "/clock" in _info(bag).stdout  # -a records every topic


def test_recorder_rejects_bad_parameters(processes, tmp_path) -> None:
    proc = processes.start("bag_recorder", "--ros-args", "-p", f"output:={tmp_path / 'b'}", name="none")
    assert proc.wait(60) == 2
    assert "nothing to record" in processes.log("none") and "Traceback" not in processes.log("none")
    proc = processes.start(
        "bag_recorder", "--ros-args", "-p", f"output:={tmp_path}", "-p", "all_topics:=true", name="exists"
    )
    assert proc.wait(60) == 2 and "exists already" in processes.log("exists")
    proc = processes.start("airdamper", "bag", "record", "-o", str(tmp_path / "c"), name="cli")
    assert proc.wait(60) == 2 and "give topics to record or -a" in processes.log("cli")


def _play_bag(path: Path, stamps_s: list[float]) -> list[bytes]:
    from rosbags.rosbag2 import StoragePlugin, Writer

    raw = encode_joint_states(np.asarray(stamps_s), "base", np.arange(len(stamps_s), dtype=float))
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/lvdt/base", JS, typestore=typestore(), offered_qos_profiles=[qos()])
        other = writer.add_connection("/other", "std_msgs/msg/Float64", typestore=typestore())
        for t, data in zip(stamps_s, raw, strict=True):
            writer.write(conn, int(t * 1e9), data)
        writer.write(other, int(stamps_s[0] * 1e9), b"\x00\x01\x00\x00" + b"\x00" * 8)
    return raw


def test_play_republishes_recorded_bytes_with_recorded_spacing_and_clock(
    processes, ros_probe, tmp_path
) -> None:
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    stamps = [100.0 + 0.05 * i for i in range(10)] + [101.2 + 0.05 * i for i in range(10)]  # 0.75 s gap
    raw = _play_bag(tmp_path / "bag", stamps)
    received: list[tuple[float, object]] = []
    ros_probe.node.create_subscription(
        JointState, "/lvdt/base", lambda m: received.append((time.monotonic(), m)), 100
    )
    clocks = ros_probe.collect("/clock", Clock)
    proc = processes.start(
        "airdamper", "bag", "play", str(tmp_path / "bag"), "--clock", "--topics", "/lvdt/base",
        "--wait-s", "30", name="play",
    )  # fmt: skip
    assert proc.wait(120) == 0, processes.log("play")
    assert wait_until(lambda: len(received) == len(raw), 10), len(received)
    positions = [m.position[0] for _, m in received]
    assert positions == list(range(len(raw)))
    assert received[0][1].header.stamp.sec == 100 and received[0][1].name == ["base"]
    times = np.array([t for t, _ in received])
    gap = times[10] - times[9]
    assert 0.4 < gap < 3.0, gap  # the recorded 0.75 s gap (generous: delivery jitters on a loaded machine)
    assert times[-1] - times[0] >= 1.2  # the recorded span is 1.65 s (a player ignoring time takes ms)
    seen = [c.clock.sec + c.clock.nanosec * 1e-9 for c in clocks]
    assert seen and min(seen) >= 99.9 and max(seen) <= 101.7 and len(seen) > 20


def test_play_bad_inputs_fail_cleanly(processes, tmp_path) -> None:
    _play_bag(tmp_path / "bag", [1.0, 2.0])
    proc = processes.start(
        "airdamper", "bag", "play", str(tmp_path / "bag"), "--topics", "/nope", name="topics"
    )
    assert proc.wait(60) == 2
    assert "topics not in bag" in processes.log("topics") and "/lvdt/base" in processes.log("topics")
    proc = processes.start("airdamper", "bag", "play", str(tmp_path / "bag"), "--rate", "-1", name="rate")
    assert proc.wait(60) == 2 and "--rate must be a positive number" in processes.log("rate")
    proc = processes.start("airdamper", "bag", "play", str(tmp_path / "nothing"), name="missing")
    assert proc.wait(60) == 2 and "does not exist" in processes.log("missing")
    assert "Traceback" not in processes.log("missing") + processes.log("rate") + processes.log("topics")


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))


def test_recorder_on_a_full_disk_exits_with_one_error_line_and_a_readable_bag(processes, ros_probe) -> None:
    """A real 1 MiB tmpfs (mounted here, unmounted at the end) filled by the recorder process."""
    import re

    from airdamper_rig.cdr import encode_joint_states as encode
    from airdamper_rig.cdr import joint_state_layout

    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mount = Path(processes.log_dir) / "tmpfs"
    mount.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)], check=True)
    try:
        bag = mount / "bag"
        proc = processes.start(
            "bag_recorder",
            "--ros-args",
            "-p",
            f"output:={bag}",
            "-p",
            "topics:=[/lvdt/base]",
            name="recorder",
        )
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        pub = ros_probe.node.create_publisher(
            JointState, "/lvdt/base", QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        )
        assert wait_until(lambda: pub.get_subscription_count() > 0, 60), processes.log("recorder")
        template = bytearray(encode([1.0], "base", [0.0])[0])
        offset = joint_state_layout(bytes(template)).position
        sent = 0
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            for _ in range(20):  # ~4 kHz in 5 ms slots: 1 MiB fills in a few seconds
                struct.pack_into("<d", template, offset, float(sent))
                pub.publish(bytes(template))
                sent += 1
            time.sleep(0.005)
        assert proc.wait(30) == 1, processes.log("recorder")
        log = processes.log("recorder")
        errors = [line for line in log.splitlines() if "ERROR" in line or "Traceback" in line]
        assert len(errors) == 1 and "disk full" in errors[0], log
        match = re.search(r"keeps all (\d+) messages written before and (\d+) of the write", errors[0])
        before, partial = int(match[1]), int(match[2])
        info = _info(bag)
        assert info.returncode == 0 and f"count={before + partial}" in info.stdout, info
        assert "warning" not in info.stderr, info.stderr  # metadata.yaml up to date
        got = _bag_positions(bag).astype(int)
        assert got.size == before + partial and before > 3000
        assert np.array_equal(got, np.arange(got[0], got[0] + got.size))  # gapless, in order
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def _talker_play(processes, ros_probe, bag: Path, topics: dict[str, Any]) -> dict[str, list[Any]]:
    """Play ``bag`` at 20x to a probe subscribed to ``topics``: every topic of the bag, so the player's wait
    for subscribers (up to 30 s on a loaded machine) ends as soon as discovery has matched them all."""
    received = {t: ros_probe.collect(t, cls, 100) for t, cls in topics.items()}
    proc = processes.start(
        "airdamper", "bag", "play", str(bag), "--rate", "20", "--wait-s", "30", name="play"
    )
    assert proc.wait(120) == 0, processes.log("play")
    return received


def test_play_publishes_every_counted_message_of_a_foreign_v4_bag(processes, ros_probe, tmp_path) -> None:
    from rcl_interfaces.msg import Log, ParameterEvent
    from std_msgs.msg import String
    from test_bag import _v4_talker_bag

    strings = _v4_talker_bag(tmp_path / "talker")
    topics = {"/topic": String, "/rosout": Log, "/parameter_events": ParameterEvent}
    received = _talker_play(processes, ros_probe, tmp_path / "talker", topics)
    assert wait_until(lambda: len(received["/topic"]) == 10, 10), len(received["/topic"])
    assert [m.data for m in received["/topic"]] == [f"Hello World: {i}" for i in range(len(strings))]
    assert "played 20 of 20 messages" in processes.log("play")


def test_play_does_not_trust_the_metadata_start_time(processes, ros_probe, tmp_path) -> None:
    """metadata.yaml says the bag starts 1 s after its first message: every message still plays."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    raw = _play_bag(tmp_path / "bag", [100.0 + 0.05 * i for i in range(20)])
    meta = tmp_path / "bag" / "metadata.yaml"
    meta.write_text(
        meta.read_text().replace(
            "nanoseconds_since_epoch: 100000000000", "nanoseconds_since_epoch: 101000000000"
        )
    )
    topics = {"/lvdt/base": JointState, "/other": Float64}
    received = _talker_play(processes, ros_probe, tmp_path / "bag", topics)
    assert wait_until(lambda: len(received["/lvdt/base"]) == len(raw), 10), len(received["/lvdt/base"])
    assert [m.position[0] for m in received["/lvdt/base"]] == list(range(len(raw)))
    assert "played 21 of 21 messages" in processes.log("play")
