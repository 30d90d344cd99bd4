"""The hardware nodes on sim time against the real sim_plant (its emulated boards, its /clock): LVDT stamps
from device time line up across the two boards, the pressure loop holds the plant, the cam turns."""

from __future__ import annotations

import itertools
import math
import uuid
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG, wait_until
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState

from airdamper_rig.model.damper import pressure_for_zeta_a
from airdamper_rig.model.geometry import RigGeometry

pytestmark = [pytest.mark.integration, pytest.mark.slow]
BOARDS = {"cam_motor": "cam_motor", "lvdt_base": "lvdt_base", "lvdt_sprung": "lvdt_sprung"}
BOARDS["pressure_controller"] = "pressure"


def overlay(tmp_path: Path) -> Path:
    """Per-test device links (a params file: node sections in files win over -p)."""
    devices = tmp_path / "devices"
    lines = ["sim_plant:", "  ros__parameters:", f"    device_dir: {devices}"]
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
    # both boards sample at the same plant instants: after mapping, the stamps pair up
    tail = a[len(a) * 2 // 3 :]  # after the 30 s fit window has filled
    idx = np.clip(np.searchsorted(b, tail), 1, len(b) - 1)
    nearest = np.where(np.abs(b[idx] - tail) < np.abs(b[idx - 1] - tail), b[idx], b[idx - 1])
    skew_us = (nearest - tail) * 1e6
    print(f"LVDT skew after mapping: median {np.median(skew_us):.0f} us, p95 |skew| "
          f"{np.percentile(np.abs(skew_us), 95):.0f} us over {len(skew_us)} samples")  # fmt: skip
    # On sim time the host clock advances in /clock steps and the receipts lag it by tens of ms, so the
    # mapping is far noisier than on hardware (the < 100 us goal is met in test_devices_clock_mapping).
    assert abs(np.median(skew_us)) < 500.0  # measured: 79-241 us median, 180-1214 us p95
    assert np.percentile(np.abs(skew_us), 95) < 2000.0  # below the 4 ms sample period: pairs never slip

    # the pressure loop holds the plant at the setpoint of zeta_a = 0.33, the cam turns at 2 Hz
    target = float(pressure_for_zeta_a(RigGeometry(), 0.33))
    assert wait_until(lambda: pressure and abs(pressure[-1].fluid_pressure - target) < 0.02 * target, 60.0)
    assert wait_until(lambda: cam and abs(cam[-1].velocity[0] - 2 * math.pi * 2.0) < 0.05, 60.0)
