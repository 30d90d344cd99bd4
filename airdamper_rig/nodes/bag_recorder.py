"""bag_recorder: records topics to a crash-safe rosbag2 bag (airdamper_rig.bag.writer).

Subscribes to raw serialized messages (the CDR bytes go to disk as received), discovers topics and types
from the graph, records each publisher's offered QoS into the metadata, stamps with the node clock (sim time
when use_sim_time is true) and flushes the bag to a readable state every ``flush_period_s`` of wall time.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile

from airdamper_rig.bag.errors import BagError
from airdamper_rig.bag.types import message_class, message_definition, qos_record
from airdamper_rig.bag.writer import STORAGES, BagWriter
from airdamper_rig.nodes.common import Diagnostics, declare, matching_qos, reject_non_finite, spin


def default_output() -> str:
    return time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


class BagRecorder(Node):
    """Node ``bag_recorder``: the parameters of contract C4 plus flush/discovery periods and queue depth."""

    def __init__(self) -> None:
        super().__init__("bag_recorder")
        reject_non_finite(self)
        output = declare(
            self, "output", "", "bag directory to create (default rosbag2_<date>)", read_only=True
        )
        topics = declare(
            self,
            "topics",
            Parameter.Type.STRING_ARRAY,
            "topics to record (empty + all_topics = every topic)",
            read_only=True,
        )
        self.all_topics = declare(
            self, "all_topics", False, "record every topic in the graph", read_only=True
        )
        storage = declare(self, "storage", "mcap", "storage plugin: mcap | sqlite3", read_only=True)
        max_size = declare(
            self,
            "max_bag_size_bytes",
            0,
            "split the bag at this file size [bytes], 0 = no split",
            minimum=0,
            maximum=2**62,
            read_only=True,
        )
        max_duration = declare(
            self,
            "max_bag_duration_s",
            0.0,
            "split the bag at this duration [s], 0 = no split",
            minimum=0.0,
            maximum=1e9,
            read_only=True,
        )
        flush_s = declare(
            self,
            "flush_period_s",
            0.5,
            "wall-clock period of making the bag readable on disk [s]",
            minimum=0.05,
            maximum=10.0,
            read_only=True,
        )
        discovery_s = declare(
            self,
            "discovery_period_s",
            0.5,
            "wall-clock period of looking for new topics [s]",
            minimum=0.05,
            maximum=10.0,
            read_only=True,
        )
        self.queue_depth = declare(
            self, "queue_depth", 2000, "subscription queue depth [messages]", minimum=1, maximum=1_000_000,
            read_only=True,
        )  # fmt: skip
        if storage not in STORAGES:
            raise ValueError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
        self.topics = [self.resolve_topic_name(t) for t in (topics or [])]
        if not self.topics and not self.all_topics:
            raise ValueError("nothing to record: give topics or set all_topics to true")
        try:
            self.writer = BagWriter(
                Path(output or default_output()), storage=storage, max_bag_size_bytes=max_size,
                max_bag_duration_s=max_duration,
            )  # fmt: skip
        except (BagError, OSError) as exc:
            raise ValueError(str(exc)) from None
        self.connections: dict[str, Any] = {}
        self._early: list[tuple[Any, bytes]] = []  # received before the (sim) clock started
        self.subscriptions_by_topic: dict[str, Any] = {}
        self.diagnostics = Diagnostics(self, hardware_id=str(self.writer.path))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(discovery_s, self.discover, clock=steady)
        self.create_timer(flush_s, self.flush, clock=steady)
        self.get_logger().info(f"recording to {self.writer.path} ({storage})")
        self.discover()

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
        except ValueError as exc:
            self.get_logger().error(f"cannot record {topic}: {exc}")
            self.subscriptions_by_topic[topic] = None
            return
        msgdef, rihs01 = message_definition(msgtype)
        self.connections[topic] = self.writer.add_topic(
            topic, msgtype, msgdef=msgdef, rihs01=rihs01, offered_qos_profiles=[_qos(p) for p in offered]
        )
        self.subscriptions_by_topic[topic] = self.create_subscription(
            cls, topic, self._callback(topic), matching_qos(offered, self.queue_depth), raw=True
        )
        self.get_logger().info(f"recording {topic} [{msgtype}]")

    def _callback(self, topic: str) -> Any:
        connection = self.connections[topic]
        clock = self.get_clock()
        write = self.writer.write

        def on_message(data: bytes) -> None:
            now = clock.now().nanoseconds
            if now == 0:  # sim time before the first /clock: held, stamped with the first clock value
                self._early.append((connection, data))
                return
            if self._early:
                for early_connection, early_data in self._early:
                    write(early_connection, now, early_data)
                self._early.clear()
            write(connection, now, data)

        return on_message

    def flush(self) -> None:
        self.writer.flush()
        counts = self.writer.topic_counts
        self.diagnostics.set(
            "OK" if counts else "WARN",
            f"recording {len(counts)} topics" if counts else "waiting for publishers",
            messages=sum(counts.values()),
            **{f"count {t}": n for t, n in counts.items()},
        )

    def close(self) -> None:
        """Finish the bag (called on SIGINT/SIGTERM by common.spin)."""
        for connection, data in self._early:  # the clock never started: keep them, stamped 0
            self.writer.write(connection, 0, data)
        self.writer.close()
        print(f"bag closed: {self.writer.path} ({self.writer.message_count} messages)", file=sys.stderr)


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
