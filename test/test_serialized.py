"""PatchedMessage: the bytes it publishes deserialize to the same message, value for value (NaN included)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64

from airdamper_rig.contract import stamp_parts
from airdamper_rig.nodes.serialized import PatchedMessage

stamps = st.floats(min_value=0.0, max_value=2.0e9, allow_nan=False)
values = st.floats(allow_nan=True, allow_infinity=True)


def same_message(data: bytes, expected) -> bool:
    """``data`` deserializes to ``expected``, every field (repr: exact for floats, and NaN equals NaN). Bytes
    are not compared: rmw leaves the CDR alignment padding uninitialised."""
    return repr(deserialize_message(data, type(expected))) == repr(expected)


def stamped(msg, t_s: float):
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp_parts(t_s)
    return msg


@settings(deadline=None)  # a wall-clock deadline: a loaded machine missed it on the first call
@given(stamps, values)
def test_an_lvdt_joint_state_is_patched_exactly(t_s: float, position: float) -> None:
    patched = PatchedMessage(JointState(name=["lvdt_base"], position=[0.0]), ["position[0]"])
    expected = stamped(JointState(name=["lvdt_base"], position=[position]), t_s)
    assert same_message(patched.fill(t_s, position), expected)


@settings(deadline=None)  # a wall-clock deadline: a loaded machine missed it on the first call
@given(stamps, values, values)
def test_a_cam_joint_state_is_patched_exactly(t_s: float, angle: float, speed: float) -> None:
    prototype = JointState(name=["cam"], position=[0.0], velocity=[0.0])
    patched = PatchedMessage(prototype, ["position[0]", "velocity[0]"])
    expected = stamped(JointState(name=["cam"], position=[angle], velocity=[speed]), t_s)
    assert same_message(patched.fill(t_s, angle, speed), expected)


@settings(deadline=None)  # a wall-clock deadline: a loaded machine missed it on the first call
@given(stamps, values)
def test_a_fluid_pressure_and_a_float64_are_patched_exactly(t_s: float, value: float) -> None:
    pressure = PatchedMessage(FluidPressure(), ["fluid_pressure"])
    assert same_message(pressure.fill(t_s, value), stamped(FluidPressure(fluid_pressure=value), t_s))
    number = PatchedMessage(Float64(), ["data"])
    assert same_message(number.fill(None, value), Float64(data=value))


def test_each_fill_replaces_the_last_and_the_prototype_is_kept() -> None:
    patched = PatchedMessage(JointState(name=["lvdt_base"], position=[0.0], effort=[7.5]), ["position[0]"])
    patched.fill(12.5, 1.0)
    msg = deserialize_message(patched.fill(3.25, -2.0), JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 250_000_000)
    assert list(msg.position) == [-2.0] and list(msg.effort) == [7.5] and list(msg.name) == ["lvdt_base"]
    assert math.isnan(deserialize_message(patched.fill(0.0, math.nan), JointState).position[0])


def test_a_field_that_is_not_there_is_refused() -> None:
    with pytest.raises(IndexError):
        PatchedMessage(JointState(name=["x"]), ["position[0]"])
    with pytest.raises(AttributeError):
        PatchedMessage(Float64(), ["value"])


def test_publish_if_heard_publishes_only_to_a_matched_subscription(ros_domain: int) -> None:
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("publish_if_heard_probe", context=context)
        publisher = node.create_publisher(Float64, "/test/publish_if_heard", 10)
        number = PatchedMessage(Float64(), ["data"])
        assert number.publish_if_heard(publisher, None, 1.0) is False  # no one listens: nothing sent
        received: list[float] = []
        node.create_subscription(Float64, "/test/publish_if_heard", lambda m: received.append(m.data), 10)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 10.0
        while not received and time.monotonic() < deadline:
            number.publish_if_heard(publisher, None, 2.5)
            executor.spin_once(timeout_sec=0.05)
        assert received and set(received) == {2.5}
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
