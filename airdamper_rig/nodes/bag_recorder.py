"""bag_recorder: records topics to a crash-safe rosbag2 bag (airdamper_rig.bag.writer).

Topics and types are discovered from the graph and each publisher's offered QoS goes into the metadata.
The recorder's subscriptions are not served by the executor, one callback per message: a steady timer
drains every ``drain_period_s`` each subscription's queue with rcl takes of the raw CDR bytes (no
deserialisation) into the writer's pending batch (three appends per message), stamped with the DDS
receive time (system clock; with use_sim_time carried over to sim time). Every ``flush_period_s`` the
batch is stored and the bag made readable on disk. So the executor wakes ~50 times a second (plus
/clock with sim time) whatever the message rate. Disk full: one error line, the bag keeps what fit,
exit code 1.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

from rclpy.clock import Clock, ClockType, ROSClock
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.type_support import check_is_valid_msg_type
from rosgraph_msgs.msg import Clock as ClockMsg

from airdamper_rig.bag.errors import BagError
from airdamper_rig.bag.receive_stamps import StampWindow
from airdamper_rig.bag.recorder_config import RECORDER_PARAMETERS, RecorderConfig
from airdamper_rig.bag.types import message_class, message_definition, qos_record
from airdamper_rig.bag.writer import BagWriter
from airdamper_rig.contract import CLOCK
from airdamper_rig.nodes.diagnostics import Diagnostics
from airdamper_rig.nodes.executors import spin
from airdamper_rig.nodes.node_parameters import declare_parameters, guard_parameter_sets
from airdamper_rig.nodes.qos import matching_qos
from airdamper_rig.nodes.rclpy_adapter import clock_tick_qos, raw_subscription, set_sim_time, take_over_clock


def default_output() -> str:
    return time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


class BagRecorder(Node):
    """Node ``bag_recorder``: records topics to a rosbag2 bag; its parameters are ``RECORDER_PARAMETERS``
    (bag/recorder_config.py)."""

    def __init__(self) -> None:
        super().__init__("bag_recorder")
        guard_parameter_sets(self)
        config = declare_parameters(self, RECORDER_PARAMETERS, RecorderConfig())
        if not config.records_something():
            raise ValueError("nothing to record: give topics or set all_topics to true")
        self.all_topics, self.queue_depth = config.all_topics, config.queue_depth
        self.topics = [self.resolve_topic_name(t) for t in config.topics]
        try:
            self.writer = BagWriter(
                Path(config.output or default_output()),
                storage=config.storage,
                max_bag_size_bytes=config.max_bag_size_bytes,
                max_bag_duration_s=config.max_bag_duration_s,
            )
        except (BagError, OSError) as exc:
            raise ValueError(str(exc)) from None
        self.clock = cast(ROSClock, self.get_clock())  # the node clock: ROS time (sim time when active)
        self.takes: list[tuple[int, Any]] = []  # (channel id, take()) per recorded topic
        self.handles: list[Any] = []
        self.early: list[tuple[int, bytes]] = []  # taken before the (sim) clock started
        self.last_sim_ns = 0
        self.subscriptions_by_topic: dict[str, Any] = {}
        self.diagnostics = Diagnostics(self, hardware_id=str(self.writer.path))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(config.discovery_period_s, self.discover, clock=steady)
        self.create_timer(config.drain_period_s, self.drain, clock=steady)
        self.create_timer(config.flush_period_s, self.flush, clock=steady)
        self.clock_take = self._drain_clock_source()
        self.get_logger().info(f"recording to {self.writer.path} ({config.storage})")
        self.discover()

    def _drain_clock_source(self) -> Callable[[], Any] | None:
        """With sim time, /clock is taken over (rclpy_adapter.take_over_clock) and read in the drain: the
        newest tick of a raw subscription sets the node clock every drain (sim time as before), instead of
        one executor wake-up per /clock message through rclpy's TimeSource."""
        if take_over_clock(self) is None:
            return None
        handle = raw_subscription(self, ClockMsg, CLOCK.name, clock_tick_qos())
        self.handles.append(handle)
        return lambda: handle.take_message(ClockMsg, True)

    def discover(self) -> None:
        """Subscribe to every wanted topic that has a publisher and is not recorded yet."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subscriptions_by_topic or not (self.all_topics or topic in self.topics):
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers or not types:
                continue
            if len(types) > 1:
                self.get_logger().warning(f"{topic} has several types {types}; recording {types[0]}")
            self._subscribe(topic, types[0], [p.qos_profile for p in publishers])

    def _subscribe(self, topic: str, msgtype: str, offered: list[QoSProfile]) -> None:
        try:
            cls = message_class(msgtype)
            check_is_valid_msg_type(cls)
        except (ValueError, NotImplementedError, RuntimeError) as exc:
            self.get_logger().error(f"cannot record {topic}: {exc}")
            self.subscriptions_by_topic[topic] = None
            return
        msgdef, rihs01 = message_definition(msgtype)
        bag_topic = self._guard(
            lambda: self.writer.add_topic(
                topic, msgtype, msgdef=msgdef, rihs01=rihs01, offered_qos_profiles=[_qos(p) for p in offered]
            )
        )
        # an rcl subscription the executor does not wait on (drained by the timer)
        handle = raw_subscription(self, cls, topic, matching_qos(offered, self.queue_depth))
        self.handles.append(handle)
        self.takes.append((bag_topic.id, lambda take=handle.take_message, cls=cls: take(cls, True)))
        self.subscriptions_by_topic[topic] = handle
        self.get_logger().info(f"recording {topic} [{msgtype}]")

    def drain(self) -> None:
        """Move every queued message of every subscription into the writer's pending batch.

        Stamps: the DDS receive time, carried over to sim time with sim time (bag/receive_stamps.py).
        """
        pending = self.writer.pending
        channel, stamp, payload = pending.channels.append, pending.stamps_ns.append, pending.payloads.append
        window = StampWindow()
        if self.clock_take is not None:
            latest = None
            while (got := self.clock_take()) is not None:
                latest = got[0]
            if latest is not None:
                set_sim_time(self.clock, latest)
        if self.clock.ros_time_is_active:
            high = self.clock.now().nanoseconds
            if high == 0:  # sim time before the first /clock: held, stamped with the first clock value
                for cid, take in self.takes:
                    while (got := take()) is not None:
                        self.early.append((cid, got[0]))
                return
            window = StampWindow.on_sim_time(high, time.time_ns(), self.last_sim_ns)
            self.last_sim_ns = high
            for cid, early in self.early:
                channel(cid), stamp(high), payload(early)
            self.early.clear()
        log_time = window.stamp
        for cid, take in self.takes:
            while (got := take()) is not None:
                channel(cid)
                payload(got[0])
                stamp(log_time(got[1]["received_timestamp"] or time.time_ns()))

    def flush(self) -> None:
        self.drain()
        self._guard(self.writer.flush)
        counts = self.writer.topic_counts
        self.diagnostics.set(
            "OK" if counts else "WARN",
            f"recording {len(counts)} topics" if counts else "waiting for publishers",
            messages=sum(counts.values()),
            **{f"count {t}": n for t, n in counts.items()},
        )

    def _guard(self, action: Any) -> Any:
        """Run a writer action; a bag error (disk full) is one error line and exit code 1."""
        try:
            return action()
        except BagError as exc:
            self.get_logger().error(str(exc))
            raise SystemExit(1) from None

    def close(self) -> None:
        """Finish the bag (called on SIGINT/SIGTERM by executors.spin)."""
        if self.writer.failure:
            return
        with contextlib.suppress(Exception):  # the context may be gone after SIGINT: keep what was taken
            self.drain()
        for cid, early in self.early:  # the clock never started: keep them, stamped 0
            self.writer.write(cid, 0, early)
        try:
            self.writer.close()
        except BagError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise SystemExit(1) from None
        print(f"bag closed: {self.writer.path} ({self.writer.message_count} messages)", file=sys.stderr)
        for handle in self.handles:
            handle.destroy_when_not_in_use()


def _qos(profile: QoSProfile) -> Any:
    return qos_record(
        history=profile.history.value,
        depth=profile.depth,
        reliability=profile.reliability.value,
        durability=profile.durability.value,
        deadline_ns=profile.deadline.nanoseconds,
        lifespan_ns=profile.lifespan.nanoseconds,
        liveliness=profile.liveliness.value,
        liveliness_lease_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


def main(args: list[str] | None = None) -> int:
    return spin(BagRecorder, args)
