"""Topics on the Foxglove server: advertised with their schema, forwarded as CDR while a client subscribes."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import foxglove
from rclpy.node import Node
from rclpy.qos import QoSProfile

from airdamper_rig.bag.types import message_class
from airdamper_rig.nodes.foxglove.clock import BridgeClock
from airdamper_rig.nodes.foxglove.forwarder import Forwarder
from airdamper_rig.nodes.qos import matching_qos
from airdamper_rig.nodes.rclpy_adapter import Taken, on_this_clock_ns
from airdamper_rig.view.foxglove_schemas import topic_schema
from airdamper_rig.view.schemas import SchemaError, cdr_stamp_ns, starts_with_stamp


@dataclass
class TopicChannel:
    """One advertised topic: its Foxglove channel, ROS type, clients subscribed, messages forwarded."""

    channel: foxglove.Channel
    msgtype: str
    stamped: bool
    subscribers: int = 0
    forwarded: int = 0


class TopicBridge:
    """Every topic with a publisher (or only ``offered`` ones) as a channel; the first client's subscribe
    starts a raw subscription (QoS matched to the publishers) on the forwarder, the last one's leave ends it.
    Log time = the message's leading stamp, else the node clock at the message's receipt."""

    def __init__(
        self,
        node: Node,
        context: foxglove.Context,
        forwarder: Forwarder,
        clock: BridgeClock,
        offered: set[str],
        queue_depth: int,
    ) -> None:
        self._node, self._context, self._forwarder, self._clock = node, context, forwarder, clock
        self.offered, self.queue_depth = offered, queue_depth
        self.channels: dict[str, TopicChannel] = {}
        self.skipped: set[str] = set()  # topics whose type has no installed definition
        self._lock = threading.Lock()

    def discover(self) -> None:
        """Advertise new topics, withdraw those that left the graph."""
        live = set()
        for topic, types in self._node.get_topic_names_and_types():
            if self.offered and topic not in self.offered:
                continue
            if not types or not self._node.count_publishers(topic):  # cheaper than the publishers' info
                continue
            live.add(topic)
            if topic not in self.channels and topic not in self.skipped:
                self._advertise(topic, types[0])
        for topic in [t for t in self.channels if t not in live]:
            self._withdraw(topic)

    def _advertise(self, topic: str, msgtype: str) -> None:
        try:
            schema = topic_schema(msgtype)
            stamped = starts_with_stamp(msgtype)
            message_class(msgtype)
        except (SchemaError, ValueError) as exc:
            self._node.get_logger().warning(f"not offering {topic} [{msgtype}]: {exc}")
            self.skipped.add(topic)
            return
        channel = foxglove.Channel(topic, message_encoding="cdr", schema=schema, context=self._context)
        self.channels[topic] = TopicChannel(channel, msgtype, stamped)
        self._node.get_logger().info(f"offering {topic} [{msgtype}]")

    def _withdraw(self, topic: str) -> None:
        with self._lock:
            entry = self.channels.pop(topic)
            if entry.subscribers:
                self._forwarder.remove(topic)
        entry.channel.close()
        self._node.get_logger().info(f"withdrew {topic}")

    def add_subscriber(self, topic: str) -> None:
        """A client subscribed (SDK thread): the first one starts the raw ROS subscription."""
        with self._lock:
            entry = self.channels.get(topic)
            if entry is None:
                return
            entry.subscribers += 1
            if entry.subscribers == 1:
                offered = [p.qos_profile for p in self._node.get_publishers_info_by_topic(topic)]
                depth = self.queue_depth
                qos = matching_qos(offered, depth) if offered else QoSProfile(depth=depth)
                self._forwarder.add(topic, topic, message_class(entry.msgtype), qos, self._forward(entry))

    def remove_subscriber(self, topic: str) -> None:
        """A client left (SDK thread): the last one ends the ROS subscription."""
        with self._lock:
            entry = self.channels.get(topic)
            if entry is None or entry.subscribers == 0:
                return
            entry.subscribers -= 1
            if entry.subscribers == 0:
                self._forwarder.remove(topic)

    def _forward(self, entry: TopicChannel) -> Callable[[Taken], None]:
        """The raw callback of one batch: CDR bytes out unchanged, timed by their leading stamp, else by the
        node clock at their receipt."""
        # BaseChannel.log: Channel.log is that call after a check of the channel's encoding per message
        log, stamped = entry.channel.base.log, entry.stamped

        def forward(taken: Taken) -> None:
            wall_ns = time.time_ns()
            offset_ns = self._clock.offset_ns(wall_ns)
            for data, received_ns in taken:
                stamp = cdr_stamp_ns(data) if stamped else None
                if stamp is None:
                    stamp = max(on_this_clock_ns(received_ns, wall_ns) + offset_ns, 0)
                log(data, stamp)
            entry.forwarded += len(taken)

        return forward
