"""foxglove_bridge: the graph on a Foxglove WebSocket server (foxglove-sdk), for the Foxglove app.

- Topics: every topic with a publisher is advertised with its ros2msg schema (airdamper_rig.view.schemas);
  while a client subscribes, a raw rclpy subscription (QoS matched to the publishers) forwards the CDR bytes
  unchanged. Log time = the message's leading stamp (header.stamp, Clock.clock), else the node clock (sim
  time with use_sim_time) at the message's receipt.
- Parameters: ``/node.param`` for every parameter of every node, get/set over the standard parameter
  services. A refused set returns the unchanged value and an error status carrying the node's reason.
  Subscribed parameters are pushed on /parameter_events.
- Services: every service of the graph. rclpy clients take messages, not bytes, so the request CDR is
  deserialized into the request type, called, and the response serialized back (topics are never decoded).
- Time: the node clock is broadcast every ``time_period_s`` (sim time when use_sim_time is true).
  On sim time the forwarding thread also feeds /clock to the node clock (take_over_clock).

Parts (nodes/foxglove/): ``forwarder`` (the forwarding thread), ``clock`` (the node clock and the /clock
take-over), ``topics``, ``services`` and ``parameters`` (each bridged kind), ``executor_calls`` (SDK thread ->
executor thread); the schemas come from view/. This module wires them to the server and the SDK's listener.

Threads: the forwarding runs on its own thread (Forwarder): raw subscriptions kept out of the node's
executor (nodes/rclpy_adapter.RawWaitSet), polled once per ``batch_period_s``, every message they hold taken
in one go. rclpy's executor rebuilds its wait set of all the node's entities and schedules a task for every
single message, and any wait set wakes the thread per batch's first message; on this machine each wake costs
about 0.1 ms of CPU (docs/view.md has the measurements). Foxglove's callbacks run on the SDK's threads;
parameter and service clients are created on the executor thread (Executor.create_task) and the SDK thread
waits for their futures with a timeout.
"""

from __future__ import annotations

from dataclasses import dataclass

import foxglove
from foxglove.websocket import Capability, ChannelView, Client, ServerListener
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from airdamper_rig.nodes.diagnostics import Diagnostics
from airdamper_rig.nodes.executors import spin
from airdamper_rig.nodes.foxglove.clock import BridgeClock
from airdamper_rig.nodes.foxglove.executor_calls import ExecutorCalls
from airdamper_rig.nodes.foxglove.forwarder import Forwarder
from airdamper_rig.nodes.foxglove.parameters import ParameterBridge
from airdamper_rig.nodes.foxglove.services import ServiceBridge
from airdamper_rig.nodes.foxglove.topics import TopicBridge
from airdamper_rig.nodes.node_parameters import declare_parameters, guard_parameter_sets
from airdamper_rig.view.bridge_config import BRIDGE_PARAMETERS, BridgeConfig


@dataclass
class Listener(ServerListener):
    """foxglove ServerListener: forwards each event to the bridge's parts (called on the SDK's threads)."""

    bridge: FoxgloveBridge

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.bridge.topic_bridge.add_subscriber(channel.topic)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self.bridge.topic_bridge.remove_subscriber(channel.topic)

    def on_get_parameters(
        self, client: Client, param_names: list[str], request_id: str | None = None
    ) -> list[foxglove.Parameter]:
        return self.bridge.parameter_bridge.get(param_names)

    def on_set_parameters(
        self, client: Client, parameters: list[foxglove.Parameter], request_id: str | None = None
    ) -> list[foxglove.Parameter]:
        return self.bridge.parameter_bridge.set(parameters)

    def on_parameters_subscribe(self, param_names: list[str]) -> None:
        self.bridge.parameter_bridge.subscribed.update(param_names)

    def on_parameters_unsubscribe(self, param_names: list[str]) -> None:
        self.bridge.parameter_bridge.subscribed.difference_update(param_names)


class FoxgloveBridge(Node):
    """Node ``foxglove_bridge``: a Foxglove WebSocket server for every topic, parameter and service."""

    def __init__(self) -> None:
        super().__init__("foxglove_bridge")
        guard_parameter_sets(self)
        config = declare_parameters(self, BRIDGE_PARAMETERS, BridgeConfig())
        self.context_fg = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name="airdamper_rig",
                host=config.address,
                port=config.port,
                capabilities=[Capability.Parameters, Capability.Services, Capability.Time],
                server_listener=Listener(self),
                supported_encodings=["cdr"],
                context=self.context_fg,
                message_backlog_size=config.client_backlog_messages,
            )
        except RuntimeError as exc:
            raise ValueError(
                f"cannot start the WebSocket server on {config.address}:{config.port}: {exc}"
            ) from None
        self.url = f"ws://{config.address}:{self.server.port}"
        self.get_logger().info(f"Foxglove WebSocket server on {self.url}")
        self.diagnostics = Diagnostics(self, hardware_id=self.url)
        self.bridge_clock = BridgeClock(self)
        self.forwarder = Forwarder(self, self._tick, config.time_period_s, config.batch_period_s)
        offered = {self.resolve_topic_name(t) for t in config.offered_topics()}
        self.topic_bridge = TopicBridge(
            self, self.context_fg, self.forwarder, self.bridge_clock, offered, config.queue_depth
        )
        calls = ExecutorCalls(self, config.call_timeout_s)
        self.service_bridge = ServiceBridge(self, self.server, calls)
        self.parameter_bridge = ParameterBridge(self, self.server, calls)
        self.bridge_clock.take_over(self.forwarder)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(config.discovery_period_s, self.discover, clock=steady)
        self.discover()

    def discover(self) -> None:
        """Advertise new topics and services, withdraw those that left the graph (about 0.7 ms a pass)."""
        self.topic_bridge.discover()
        self.service_bridge.discover()
        error = self.forwarder.error
        channels = self.topic_bridge.channels.values()
        self.diagnostics.set(
            "ERROR" if error else "OK",
            f"forwarding stopped: {error}" if error else f"serving {self.url}",
            channels=len(channels),
            services=len(self.service_bridge.entries),
            subscribed_topics=sum(1 for c in channels if c.subscribers),
            forwarded=sum(c.forwarded for c in channels),
            skipped=",".join(sorted(self.topic_bridge.skipped | self.service_bridge.skipped)),
        )

    def _tick(self) -> None:
        """Every ``time_period_s`` on the forwarding thread: the node clock (set from /clock on the
        take-over) broadcast to the clients."""
        now = self.bridge_clock.now_ns()
        if now > 0:
            self.server.broadcast_time(now)

    def close(self) -> None:
        """Stop forwarding and the server (called on SIGINT/SIGTERM by executors.spin)."""
        self.forwarder.stop()
        self.server.stop()


def main(args: list[str] | None = None) -> int:
    return spin(FoxgloveBridge, args)


if __name__ == "__main__":
    raise SystemExit(main())
