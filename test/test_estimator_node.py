"""The real transmissibility_estimator process over DDS: synthetic LVDT/cam streams in, a point out."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from conftest import wait_until
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time

from airdamper_rig.estimation.synthetic import StreamSpec, steady_record
from airdamper_rig.nodes.transmissibility_msgs import msg_to_rows

pytestmark = pytest.mark.integration

STREAM_QOS = QoSProfile(depth=2000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(
    depth=1,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


def _joint(name: str, t_s: float, position: float = math.nan, velocity: float | None = None):
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp = Time(nanoseconds=round(t_s * 1e9)).to_msg()
    msg.name = [name]
    msg.position = [position]
    if velocity is not None:
        msg.velocity = [velocity]
    return msg


def _publish_record(probe, record, frequency_hz: float, pressure_pa: float) -> None:
    """Publish both LVDT streams and a 50 Hz cam stream in time order, paced (about 5x real time)."""
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64

    node = probe.node
    pubs = {
        "base": node.create_publisher(JointState, "/lvdt/base", STREAM_QOS),
        "sprung": node.create_publisher(JointState, "/lvdt/sprung", STREAM_QOS),
        "cam": node.create_publisher(JointState, "/cam/joint_state", 50),
    }
    pressure = node.create_publisher(FluidPressure, "/damper/pressure", 10)
    zeta = node.create_publisher(Float64, "/damper/zeta_a", 10)
    k = node.create_publisher(Float64, "/damper/k", 10)
    assert wait_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 30.0)
    assert wait_until(lambda: all(p.get_subscription_count() > 0 for p in (pressure, zeta, k)), 30.0)
    t_cam = np.arange(record.tu[0], record.tu[-1], 0.02)
    events = (
        [(t, "base", _joint("base", t, v)) for t, v in zip(record.tu, record.u, strict=True)]
        + [(t, "sprung", _joint("sprung_mass", t, v)) for t, v in zip(record.tx, record.x, strict=True)]
        + [(t, "cam", _joint("cam", t, 0.0, 2.0 * math.pi * frequency_hz)) for t in t_cam]
    )
    events.sort(key=lambda e: e[0])
    for i, (t, key, msg) in enumerate(events):
        pubs[key].publish(msg)
        if i % 100 == 0:
            p = FluidPressure()
            p.header.stamp = Time(nanoseconds=round(t * 1e9)).to_msg()
            p.fluid_pressure = pressure_pa
            pressure.publish(p)
            zeta.publish(Float64(data=0.33))
            k.publish(Float64(data=0.41))
            time.sleep(0.04)


def test_point_within_its_uncertainty_of_the_truth(processes, ros_probe) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64MultiArray

    proc = processes.start(
        "transmissibility_estimator",
        "--ros-args",
        "-p", "target_rel_std:=0.002",
        "-p", "steady_cycles:=6.0",
        name="estimator",
    )  # fmt: skip
    points = ros_probe.collect("/transmissibility/point", Float64MultiArray, 50)
    diagnostics = ros_probe.collect("/diagnostics", DiagnosticArray, 50)
    rng = np.random.default_rng(7)
    f_hz, ratio, phase = 2.0, 1.8, -0.7
    record = steady_record(
        rng,
        frequency_hz=f_hz,
        duration_s=14.0,
        ratio=ratio,
        phase_rad=phase,
        base=StreamSpec(rate_hz=250.0, drift_m_per_s=4e-6, harmonics={2: 0.02}),
        sprung=StreamSpec(rate_hz=250.0, clock_offset_s=1.3e-3, clock_drift_ppm=50.0, harmonics={3: 0.01}),
    )
    _publish_record(ros_probe, record, f_hz, pressure_pa=2.0e5)
    assert wait_until(lambda: len(points) >= 1, 60.0), processes.log("estimator")
    assert proc.poll() is None
    (row,) = msg_to_rows(points[0])
    assert abs(row["frequency_hz"] - f_hz) < 1e-3
    assert 0.0 < row["mt1_std"] / row["mt1"] <= 0.002
    assert abs(row["mt1"] - ratio) < 4.0 * row["mt1_std"], row
    assert abs(math.radians(row["phase_deg"]) - phase) < 4.0 * math.radians(row["phase_std_deg"]), row
    assert row["mt1_ci95_low"] < ratio < row["mt1_ci95_high"] or abs(row["mt1"] - ratio) < 3 * row["mt1_std"]
    assert row["pressure_pa"] == pytest.approx(2.0e5)
    assert row["zeta_a"] == pytest.approx(0.33) and row["k"] == pytest.approx(0.41)
    assert row["steady"] == 1.0 and row["converged"] == 1.0
    assert row["thd_base"] == pytest.approx(0.02, rel=0.2)
    assert row["lambda"] == pytest.approx(f_hz / 2.4784, rel=1e-3)

    curves = ros_probe.collect("/transmissibility/curve", Float64MultiArray, LATCHED)
    assert wait_until(lambda: any(len(msg_to_rows(c)) == 1 for c in curves), 30.0)
    assert msg_to_rows(curves[-1])[0]["mt1"] == row["mt1"]

    def estimator_status():
        for d in diagnostics:
            for s in d.status:
                if s.name.endswith("transmissibility_estimator"):
                    yield {kv.key: kv.value for kv in s.values}

    assert wait_until(lambda: any("snr_sprung_db" in v for v in estimator_status()), 20.0)
    last = [v for v in estimator_status() if "snr_sprung_db" in v][-1]
    assert float(last["snr_sprung_db"]) > 30.0 and last["state"] == "idle" and int(last["points"]) == 1


def test_bad_parameters_are_rejected_with_a_reason(processes, ros_probe) -> None:
    processes.start("transmissibility_estimator", name="estimator")
    client = ros_probe.parameter_client("transmissibility_estimator")
    assert client.wait_for_services(timeout_sec=30.0)
    cases = [
        (Parameter("target_rel_std", value=float("nan")), "target_rel_std"),
        (Parameter("min_frequency_hz", value=50.0), "max_frequency_hz"),
        (Parameter("target_rel_std", value=-1.0), "target_rel_std"),
    ]
    for param, reason in cases:
        (result,) = ros_probe.call(client.set_parameters([param])).results
        assert not result.successful, param.name
        assert reason in result.reason
    (ok,) = ros_probe.call(client.set_parameters([Parameter("target_rel_std", value=0.01)])).results
    assert ok.successful
    values = ros_probe.call(client.get_parameters(["target_rel_std", "harmonics"])).values
    assert values[0].double_value == 0.01 and values[1].integer_value == 5
