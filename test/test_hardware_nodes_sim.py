"""The hardware nodes on sim time against the real sim_plant (its emulated boards, its /clock): LVDT stamps
from device time sit on the true sample instants and line up across the two boards to microseconds, the
pressure loop holds the plant, the cam turns."""

from __future__ import annotations

import itertools
import math
import uuid
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG, wait_until
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState

from airdamper_rig.model.damper import pressure_for_zeta_a
from airdamper_rig.model.geometry import RigGeometry

pytestmark = [pytest.mark.integration, pytest.mark.graph, pytest.mark.slow]
BOARDS = {"cam_motor": "cam_motor", "lvdt_base": "lvdt_base", "lvdt_sprung": "lvdt_sprung"}
BOARDS["pressure_controller"] = "pressure"
RATE_HZ = 250.0  # the LVDT rate of rig.yaml


def overlay(tmp_path: Path) -> Path:
    """Per-test device links (a params file: node sections in files win over -p)."""
    devices = tmp_path / "devices"
    lines = ["sim_plant:", "  ros__parameters:", f"    device_dir: {devices}"]
    lines += [f"    lvdt_sample_rate_hz: {RATE_HZ}"]  # boards boot at the nodes' rate: samples at k / RATE_HZ
    for node, board in BOARDS.items():
        lines += [f"{node}:", "  ros__parameters:", f"    port: {devices / board}"]
    lines += ["    target_zeta_a: 0.33"]  # (pressure_controller, last section)
    lines += ["cam_motor:", "  ros__parameters:", "    excitation_hz: 2.0", "    ramp_hz_per_s: 2.0"]
    path = tmp_path / "overlay.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


TOPICS = ("/clock", "/lvdt/base", "/lvdt/sprung", "/cam/joint_state", "/damper/pressure_filtered")


def remaps(tag: str) -> list[str]:
    """Private topic names: another graph sharing the random ROS_DOMAIN_ID cannot leak into this test."""
    return [arg for topic in TOPICS for arg in ("-r", f"{topic}:=/{tag}{topic}")]


def stamp_s(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def test_hardware_nodes_on_sim_time(processes, ros_probe, tmp_path: Path) -> None:
    params = ["--params-file", str(CONFIG / "rig.yaml"), "--params-file", str(CONFIG / "sim.yaml")]
    params += ["--params-file", str(overlay(tmp_path))]
    tag = f"t{uuid.uuid4().hex[:8]}"
    params += remaps(tag)
    qos = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
    base = ros_probe.collect(f"/{tag}/lvdt/base", JointState, qos)
    sprung = ros_probe.collect(f"/{tag}/lvdt/sprung", JointState, qos)
    cam = ros_probe.collect(f"/{tag}/cam/joint_state", JointState)
    pressure = ros_probe.collect(f"/{tag}/damper/pressure_filtered", FluidPressure)
    clock = ros_probe.collect(f"/{tag}/clock", Clock)
    diagnostics = ros_probe.collect("/diagnostics", DiagnosticArray)
    processes.start("sim_plant", "--ros-args", *params, name="sim_plant")
    assert wait_until(lambda: (tmp_path / "devices" / "pressure").exists(), 60.0), processes.log("sim_plant")
    for node in BOARDS:
        exe = "lvdt_publisher" if node.startswith("lvdt") else node
        processes.start(exe, "--ros-args", *params, "-r", f"__node:={node}", name=node)
    assert wait_until(lambda: len(base) > 9000 and len(sprung) > 9000, 180.0), processes.dump_logs()

    # stamps are sim time (near /clock), strictly increasing, one per device sample
    now = clock[-1].clock.sec + 1e-9 * clock[-1].clock.nanosec
    assert abs(stamp_s(base[-1]) - now) < 5.0  # sim time, not system time (the probe may lag a little)
    a = np.array([stamp_s(m) for m in list(base)])
    b = np.array([stamp_s(m) for m in list(sprung)])
    assert all(y > x for x, y in itertools.pairwise(a))
    # both boards sample at the plant instants k / RATE_HZ: after mapping, each stamp sits on that grid
    # and the stamps of the two boards pair up
    tail_a, tail_b = a[len(a) // 2 :], b[len(b) // 2 :]  # after the mapping has settled
    error_us = {
        n: (x - np.round(x * RATE_HZ) / RATE_HZ) * 1e6 for n, x in (("base", tail_a), ("sprung", tail_b))
    }
    both = tail_a[(tail_a > tail_b[0]) & (tail_a < tail_b[-1])]  # the instants both streams cover
    idx = np.searchsorted(tail_b, both)
    pair = np.where(np.abs(tail_b[idx] - both) < np.abs(tail_b[idx - 1] - both), idx, idx - 1)
    skew_us = (tail_b[pair] - both) * 1e6
    for name, e in (*error_us.items(), ("skew", skew_us)):
        p95 = np.percentile(np.abs(e), 95)
        print(f"LVDT {name} after mapping: median {np.median(e):.1f} us, p95 |.| {p95:.1f} us")
    # Without the plant's exact board-clock pairs a reader that lost the race against /clock for a while
    # kept ~1 ms excursions (one fresh clone: p95 1024 us); with them every stamp sits on its instant
    # (the device counter is whole microseconds; 46 us would be 0.1 deg at 6 Hz)
    for e in (*error_us.values(), skew_us):
        assert abs(np.median(e)) < 2.0 and np.percentile(np.abs(e), 95) < 5.0
    references = {
        s.name: {v.key: v.value for v in s.values} for m in list(diagnostics) for s in m.status
    }  # fmt: skip
    for node in ("lvdt_base", "lvdt_sprung"):
        values = references[f"/{node}"]  # its newest status
        assert int(values["clock_references"]) > 50 and values["clock_references_rejected"] == "0", values

    # the pressure loop holds the plant at the setpoint of zeta_a = 0.33, the cam turns at 2 Hz
    target = float(pressure_for_zeta_a(RigGeometry(), 0.33))
    assert wait_until(lambda: pressure and abs(pressure[-1].fluid_pressure - target) < 0.02 * target, 60.0)
    assert wait_until(lambda: cam and abs(cam[-1].velocity[0] - 2 * math.pi * 2.0) < 0.05, 60.0)
