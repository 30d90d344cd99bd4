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

Threads: the forwarding runs on its own thread (Forwarder): raw subscriptions kept out of the node's
executor (nodes/rclpy_adapter.RawWaitSet), polled once per ``batch_period_s``, every message they hold taken
in one go. rclpy's executor rebuilds its wait set of all the node's entities and schedules a task for every
single message, and any wait set wakes the thread per batch's first message; on this machine each wake costs
about 0.1 ms of CPU (docs/view.md has the measurements). Foxglove's callbacks run on the SDK's threads;
parameter and service clients are created on the executor thread (Executor.create_task) and the SDK thread
waits for their futures with a timeout.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import foxglove
from foxglove import MessageSchema, Schema, Service, ServiceSchema, StatusLevel
from foxglove.websocket import Capability, ChannelView, Client, ServerListener
from rcl_interfaces.msg import ParameterEvent
from rclpy.clock import Clock, ClockType, ROSClock
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message, serialize_message

from airdamper_rig.bag.types import message_class
from airdamper_rig.contract import CLOCK
from airdamper_rig.nodes.diagnostics import Diagnostics
from airdamper_rig.nodes.executors import spin
from airdamper_rig.nodes.node_parameters import declare_parameters, guard_parameter_sets
from airdamper_rig.nodes.qos import matching_qos
from airdamper_rig.nodes.rclpy_adapter import (
    RawWaitSet,
    Taken,
    clock_tick_qos,
    on_this_clock_ns,
    set_clock_ns,
    take_over_clock,
)
from airdamper_rig.view import params as fgparams
from airdamper_rig.view.bridge_config import BRIDGE_PARAMETERS, BridgeConfig
from airdamper_rig.view.schemas import (
    SchemaError,
    cdr_stamp_ns,
    message_schema,
    service_schemas,
    starts_with_stamp,
)

T = TypeVar("T")
TICK_SLACK_S = 0.001  # a tick this close is due now: no extra wake for it


@dataclass
class TopicChannel:
    """One advertised topic: its Foxglove channel, ROS type, clients subscribed, messages forwarded."""

    channel: foxglove.Channel
    msgtype: str
    stamped: bool
    subscribers: int = 0
    forwarded: int = 0


@dataclass
class ServiceEntry:
    """One advertised service: its ROS type and (once called) the rclpy client."""

    srvtype: str
    client: Any = None
    calls: int = 0


class Forwarder:
    """The forwarding loop on its own thread, over a RawWaitSet (raw subscriptions no executor sees).

    Every ``batch_s`` it takes what each subscription holds and hands that batch to the subscription's
    callback in one call, then sleeps: a poll, because a wait set wakes the thread for the first message of
    every batch and each blocking wait costs tens of us of CPU (docs/view.md); the subscriptions' queues
    hold the messages meanwhile. ``batch_s`` 0 forwards every message as it arrives, through the wait set.
    ``on_tick`` runs every ``tick_s`` (the time broadcast). Subscriptions are added and removed on this
    thread (requests from other threads are queued)."""

    def __init__(self, node: Node, on_tick: Callable[[], None], tick_s: float, batch_s: float) -> None:
        self._node, self._on_tick, self._tick_s, self._batch_s = node, on_tick, tick_s, batch_s
        self._lock = threading.Lock()
        self._changes: list[tuple[str, Any]] = []  # (key, (topic, class, qos, forward) or None to remove)
        self._forward: dict[str, Callable[[Taken], None]] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()  # ends a poll's sleep early
        self.error = ""
        self._waitset = RawWaitSet(node)
        self._thread = threading.Thread(target=self._run, name="foxglove-forwarder", daemon=True)
        self._thread.start()

    def add(
        self, key: str, topic: str, msg_class: Any, qos: QoSProfile, forward: Callable[[Taken], None]
    ) -> None:
        """Subscribe ``topic`` under ``key`` (replacing what had that key); thread-safe."""
        self._change(key, (topic, msg_class, qos, forward))

    def remove(self, key: str) -> None:
        self._change(key, None)

    def _change(self, key: str, what: Any) -> None:
        with self._lock:
            self._changes.append((key, what))
        self._interrupt()

    def stop(self) -> None:
        self._stop.set()
        self._interrupt()
        self._thread.join(5)

    def _interrupt(self) -> None:
        self._wake.set()
        self._waitset.wake()

    def _apply_changes(self) -> None:
        with self._lock:
            changes, self._changes = self._changes, []
        for key, what in changes:
            self._forward.pop(key, None)
            if what is None:
                self._waitset.unsubscribe(key)
            else:
                topic, msg_class, qos, forward = what
                self._waitset.subscribe(key, topic, msg_class, qos)
                self._forward[key] = forward

    def _run(self) -> None:
        next_tick = time.monotonic()
        try:
            while not self._stop.is_set() and self._waitset.ok():
                self._apply_changes()
                for key, forward in self._forward.items():
                    if taken := self._waitset.take(key):
                        forward(taken)
                now = time.monotonic()
                if now >= next_tick - TICK_SLACK_S:
                    self._on_tick()
                    next_tick = now + self._tick_s
                self._sleep(next_tick - now)
        except Exception as exc:  # shown on /diagnostics; an RCLError after shutdown is the normal way out
            if self._waitset.ok():
                self.error = f"{type(exc).__name__}: {exc}"
                self._node.get_logger().error(f"forwarding stopped: {self.error}")
        finally:
            self._waitset.destroy()

    def _sleep(self, until_tick_s: float) -> None:
        """Until the next batch (or tick); with ``batch_s`` 0 until a message arrives."""
        if self._batch_s > 0:
            self._wake.wait(min(self._batch_s, until_tick_s))
            self._wake.clear()  # a change that set it is in self._changes, applied next
        else:
            self._waitset.wait(until_tick_s)


@dataclass
class Listener(ServerListener):
    """foxglove ServerListener: forwards each event to the bridge (called on the SDK's threads)."""

    bridge: FoxgloveBridge
    subscribed_parameters: set[str] = field(default_factory=set)

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.bridge.add_subscriber(channel.topic)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self.bridge.remove_subscriber(channel.topic)

    def on_get_parameters(
        self, client: Client, param_names: list[str], request_id: str | None = None
    ) -> list[foxglove.Parameter]:
        return self.bridge.get_remote_parameters(param_names)

    def on_set_parameters(
        self, client: Client, parameters: list[foxglove.Parameter], request_id: str | None = None
    ) -> list[foxglove.Parameter]:
        return self.bridge.set_remote_parameters(parameters)

    def on_parameters_subscribe(self, param_names: list[str]) -> None:
        self.subscribed_parameters.update(param_names)

    def on_parameters_unsubscribe(self, param_names: list[str]) -> None:
        self.subscribed_parameters.difference_update(param_names)


class FoxgloveBridge(Node):
    """Node ``foxglove_bridge``: a Foxglove WebSocket server for every topic, parameter and service."""

    def __init__(self) -> None:
        super().__init__("foxglove_bridge")
        guard_parameter_sets(self)
        config = declare_parameters(self, BRIDGE_PARAMETERS, BridgeConfig())
        self.call_timeout_s, self.queue_depth = config.call_timeout_s, config.queue_depth
        self.topics = {self.resolve_topic_name(t) for t in config.offered_topics()}
        self.channels: dict[str, TopicChannel] = {}
        self.service_entries: dict[str, ServiceEntry] = {}
        self.skipped: set[str] = set()  # topics/services whose type has no installed definition
        self._parameter_clients: dict[str, AsyncParameterClient] = {}
        self._own_prefix = self.get_fully_qualified_name() + "/"
        self.context_fg = foxglove.Context()
        self.listener = Listener(self)
        try:
            self.server = foxglove.start_server(
                name="airdamper_rig",
                host=config.address,
                port=config.port,
                capabilities=[Capability.Parameters, Capability.Services, Capability.Time],
                server_listener=self.listener,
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
        self._subscribers_lock = threading.Lock()
        self._sim_stamp_ns: int | None = None  # the newest /clock tick (take-over), and the one last set
        self._set_stamp_ns: int | None = None
        self._sim_offset_ns: int | None = None  # sim time minus system time at that tick's receipt
        self.forwarder = Forwarder(self, self._tick, config.time_period_s, config.batch_period_s)
        self.take_over_clock()
        self.create_subscription(ParameterEvent, "/parameter_events", self._on_parameter_event, 100)
        self.create_timer(
            config.discovery_period_s, self.discover, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        self.discover()

    # -- threads ---------------------------------------------------------------------------------------------
    def run_soon(self, fn: Callable[[], Any]) -> Any:
        """Schedule ``fn`` on the executor thread (thread-safe); returns the rclpy Task."""
        executor = self.executor
        if executor is None:
            raise RuntimeError("the bridge is not spinning")
        return executor.create_task(fn)

    def on_executor(self, fn: Callable[[], T], timeout_s: float) -> T:
        """Run ``fn`` on the executor thread and return its result (called from an SDK thread)."""
        return self.wait(self.run_soon(fn), timeout_s)

    def wait(self, future: Any, timeout_s: float) -> Any:
        """Block (off the executor thread) until an rclpy future is done; TimeoutError otherwise."""
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout_s):
            future.cancel()
            raise TimeoutError(f"no answer from the graph in {timeout_s:g} s")
        return future.result()

    # -- topics ----------------------------------------------------------------------------------------------
    def discover(self) -> None:
        """Advertise new topics and services, withdraw those that left the graph (about 0.7 ms a pass)."""
        live = set()
        for topic, types in self.get_topic_names_and_types():
            if self.topics and topic not in self.topics:
                continue
            if not types or not self.count_publishers(topic):  # cheaper than the publishers' info
                continue
            live.add(topic)
            if topic not in self.channels and topic not in self.skipped:
                self._advertise_topic(topic, types[0])
        for topic in [t for t in self.channels if t not in live]:
            self._withdraw_topic(topic)
        self._discover_services()
        self.diagnostics.set(
            "ERROR" if self.forwarder.error else "OK",
            f"forwarding stopped: {self.forwarder.error}" if self.forwarder.error else f"serving {self.url}",
            channels=len(self.channels),
            services=len(self.service_entries),
            subscribed_topics=sum(1 for c in self.channels.values() if c.subscribers),
            forwarded=sum(c.forwarded for c in self.channels.values()),
            skipped=",".join(sorted(self.skipped)),
        )

    def _advertise_topic(self, topic: str, msgtype: str) -> None:
        try:
            schema = message_schema(msgtype)
            stamped = starts_with_stamp(msgtype)
            message_class(msgtype)
        except (SchemaError, ValueError) as exc:
            self.get_logger().warning(f"not offering {topic} [{msgtype}]: {exc}")
            self.skipped.add(topic)
            return
        channel = foxglove.Channel(
            topic,
            message_encoding="cdr",
            schema=Schema(name=msgtype, encoding="ros2msg", data=schema.encode()),
            context=self.context_fg,
        )
        self.channels[topic] = TopicChannel(channel, msgtype, stamped)
        self.get_logger().info(f"offering {topic} [{msgtype}]")

    def _withdraw_topic(self, topic: str) -> None:
        with self._subscribers_lock:
            entry = self.channels.pop(topic)
            if entry.subscribers:
                self.forwarder.remove(topic)
        entry.channel.close()
        self.get_logger().info(f"withdrew {topic}")

    def add_subscriber(self, topic: str) -> None:
        """A client subscribed (SDK thread): the first one starts the raw ROS subscription."""
        with self._subscribers_lock:
            entry = self.channels.get(topic)
            if entry is None:
                return
            entry.subscribers += 1
            if entry.subscribers == 1:
                offered = [p.qos_profile for p in self.get_publishers_info_by_topic(topic)]
                qos = (
                    matching_qos(offered, self.queue_depth) if offered else QoSProfile(depth=self.queue_depth)
                )
                self.forwarder.add(topic, topic, message_class(entry.msgtype), qos, self._forwarder(entry))

    def remove_subscriber(self, topic: str) -> None:
        """A client left (SDK thread): the last one ends the ROS subscription."""
        with self._subscribers_lock:
            entry = self.channels.get(topic)
            if entry is None or entry.subscribers == 0:
                return
            entry.subscribers -= 1
            if entry.subscribers == 0:
                self.forwarder.remove(topic)

    def _forwarder(self, entry: TopicChannel) -> Callable[[Taken], None]:
        """The raw callback of one batch: CDR bytes out unchanged, timed by their leading stamp, else by the
        node clock at their receipt."""
        # BaseChannel.log: Channel.log is that call after a check of the channel's encoding per message
        log, stamped = entry.channel.base.log, entry.stamped

        def forward(taken: Taken) -> None:
            wall_ns = time.time_ns()
            offset_ns = self._clock_offset_ns(wall_ns)
            for data, received_ns in taken:
                stamp = cdr_stamp_ns(data) if stamped else None
                if stamp is None:
                    stamp = max(on_this_clock_ns(received_ns, wall_ns) + offset_ns, 0)
                log(data, stamp)
            entry.forwarded += len(taken)

        return forward

    def _clock_offset_ns(self, wall_ns: int) -> int:
        """Node clock minus this host's system clock [ns]: a receipt time plus this is the node time then.
        On the /clock take-over it comes from the newest tick's stamp and receipt; otherwise from now()."""
        if self._sim_offset_ns is not None:
            return self._sim_offset_ns
        return self.get_clock().now().nanoseconds - wall_ns

    def take_over_clock(self) -> None:
        """On sim time, read /clock on the forwarding thread instead of through rclpy's TimeSource (whose
        executor subscription was most of the bridge's idle CPU). Each batch's newest tick (the subscription
        keeps only that one) gives the sim time and its offset from the tick's receipt; the node clock is set
        to it once per ``time_period_s``, before the time broadcast (a set costs about 60 us here)."""
        if take_over_clock(self) is None:
            return

        def on_clock(taken: Taken) -> None:
            data, received_ns = taken[-1]
            stamp = cdr_stamp_ns(data)
            if stamp is not None:
                self._sim_stamp_ns = stamp
                self._sim_offset_ns = stamp - on_this_clock_ns(received_ns, time.time_ns())

        self.forwarder.add("node clock", CLOCK.name, message_class(CLOCK.type), clock_tick_qos(), on_clock)

    def _tick(self) -> None:
        """Every ``time_period_s`` on the forwarding thread: the node clock set from /clock (on the
        take-over), then broadcast to the clients."""
        clock = self.get_clock()
        stamp = self._sim_stamp_ns
        if isinstance(clock, ROSClock) and stamp is not None and stamp != self._set_stamp_ns:
            set_clock_ns(clock, stamp)
            self._set_stamp_ns = stamp
        now = clock.now().nanoseconds
        if now > 0:
            self.server.broadcast_time(now)

    # -- services --------------------------------------------------------------------------------------------
    def _discover_services(self) -> None:
        live = {}
        for name, types in self.get_service_names_and_types():
            if name.startswith(self._own_prefix) or not types:
                continue
            live[name] = types[0]
        for name in [n for n in self.service_entries if n not in live]:
            self.server.remove_services([name])
            del self.service_entries[name]
        for name, srvtype in live.items():
            if name not in self.service_entries and name not in self.skipped:
                self._advertise_service(name, srvtype)

    def _advertise_service(self, name: str, srvtype: str) -> None:
        try:
            request, response = service_schemas(srvtype)
            message_class(srvtype)
        except (SchemaError, ValueError) as exc:
            self.get_logger().warning(f"not offering service {name} [{srvtype}]: {exc}")
            self.skipped.add(name)
            return
        schema = ServiceSchema(
            srvtype,
            request=MessageSchema(
                encoding="cdr",
                schema=Schema(name=f"{srvtype}_Request", encoding="ros2msg", data=request.encode()),
            ),
            response=MessageSchema(
                encoding="cdr",
                schema=Schema(name=f"{srvtype}_Response", encoding="ros2msg", data=response.encode()),
            ),
        )
        self.service_entries[name] = ServiceEntry(srvtype)
        self.server.add_services([Service(name, schema=schema, handler=self._service_handler(name))])

    def _service_handler(self, name: str) -> Callable[[foxglove.ServiceRequest], bytes]:
        def handle(request: foxglove.ServiceRequest) -> bytes:
            """SDK thread: CDR request -> ROS call -> CDR response; an exception fails the call (its text)."""
            if request.encoding != "cdr":
                raise ValueError(f"{name}: only cdr requests are supported, got {request.encoding!r}")
            entry = self.service_entries.get(name)
            if entry is None:
                raise RuntimeError(f"{name} is no longer in the graph")
            srv = message_class(entry.srvtype)
            client = self.on_executor(lambda: self._service_client(name, srv), self.call_timeout_s)
            if not client.service_is_ready():
                raise RuntimeError(f"{name} has no server")
            ros_request = deserialize_message(bytes(request.payload), srv.Request)
            response = self.wait(client.call_async(ros_request), self.call_timeout_s)
            entry.calls += 1
            return serialize_message(response)

        return handle

    def _service_client(self, name: str, srv: Any) -> Any:
        entry = self.service_entries[name]
        if entry.client is None:
            entry.client = self.create_client(srv, name)
        return entry.client

    # -- parameters ------------------------------------------------------------------------------------------
    def _parameter_client(self, node: str) -> AsyncParameterClient:
        if node not in self._parameter_clients:
            self._parameter_clients[node] = AsyncParameterClient(self, node)
        return self._parameter_clients[node]

    def _client_for(self, node: str) -> AsyncParameterClient | None:
        """The node's parameter client when its services are up (None otherwise); SDK thread."""
        client = self.on_executor(lambda: self._parameter_client(node), self.call_timeout_s)
        return client if client.services_are_ready() else None

    def _parameter_nodes(self) -> list[str]:
        own = self.get_fully_qualified_name()
        names = []
        for name, namespace in self.get_node_names_and_namespaces():
            full = f"{namespace.rstrip('/')}/{name}"
            if full != own and not name.startswith("_"):
                names.append(full)
        return sorted(set(names))

    def _node_values(self, node: str, names: list[str] | None) -> dict[str, Any]:
        """{name: python value} of ``node`` (every parameter when ``names`` is None); SDK thread."""
        client = self._client_for(node)
        if client is None:
            return {}
        if names is None:
            names = list(self.wait(client.list_parameters([], 0), self.call_timeout_s).result.names)
        values = self.wait(client.get_parameters(names), self.call_timeout_s).values
        return {n: parameter_value_to_python(v) for n, v in zip(names, values, strict=True)}

    def get_remote_parameters(self, full_names: list[str]) -> list[foxglove.Parameter]:
        """Foxglove getParameters: every parameter of every node for [], else the named ones."""
        if full_names:
            try:
                wanted: dict[str, list[str] | None] = dict(fgparams.group_by_node(full_names))
            except ValueError as exc:
                self.server.publish_status(str(exc), StatusLevel.Warning)
                return []
        else:
            wanted = dict.fromkeys(self.on_executor(self._parameter_nodes, self.call_timeout_s))
        out = []
        for node, names in wanted.items():
            try:
                values = self._node_values(node, names)
            except TimeoutError:
                self.get_logger().warning(f"parameters of {node} did not answer")
                continue
            out += [
                fgparams.to_foxglove(fgparams.foxglove_name(node, n), v) for n, v in sorted(values.items())
            ]
        return out

    def set_remote_parameters(self, parameters: list[foxglove.Parameter]) -> list[foxglove.Parameter]:
        """Foxglove setParameters: forward each to its node; refusals become error statuses with the reason.

        Returns the values the nodes hold afterwards (the unchanged value where refused)."""
        requested: dict[str, dict[str, Any]] = {}
        for p in parameters:
            try:
                node, name = fgparams.split_name(p.name)
            except ValueError as exc:
                self.server.publish_status(str(exc), StatusLevel.Error)
                continue
            requested.setdefault(node, {})[name] = p.get_value()
        out = []
        for node, values in requested.items():
            try:
                out += self._set_on_node(node, values)
            except TimeoutError as exc:
                self.server.publish_status(f"{node}: set parameters failed: {exc}", StatusLevel.Error)
        return out

    def _set_on_node(self, node: str, values: dict[str, Any]) -> list[foxglove.Parameter]:
        client = self._client_for(node)
        if client is None:
            self.server.publish_status(f"{node} has no parameter services", StatusLevel.Error)
            return []
        names = list(values)
        current = self._node_values(node, names)
        ros = [Parameter(n, value=fgparams.coerce(values[n], current.get(n))) for n in names]
        results = self.wait(client.set_parameters(ros), self.call_timeout_s).results
        for p, result in zip(ros, results, strict=True):
            full = fgparams.foxglove_name(node, p.name)
            if result.successful:
                self.server.remove_status([full])
                self.get_logger().info(f"set {full} = {fgparams.describe(p.value)}")
            else:
                reason = result.reason or "refused"
                text = f"{full} = {fgparams.describe(p.value)} refused: {reason}"
                self.server.publish_status(text, StatusLevel.Error, id=full)
                self.get_logger().warning(text)
        after = self._node_values(node, names)
        return [fgparams.to_foxglove(fgparams.foxglove_name(node, n), after.get(n)) for n in names]

    def _on_parameter_event(self, event: ParameterEvent) -> None:
        """Push changed values of subscribed parameters to the clients (executor thread)."""
        subscribed = self.listener.subscribed_parameters
        if not subscribed:
            return
        updates = []
        for p in [*event.new_parameters, *event.changed_parameters]:
            full = fgparams.foxglove_name(event.node, p.name)
            if full in subscribed:
                updates.append(fgparams.to_foxglove(full, parameter_value_to_python(p.value)))
        updates += [
            fgparams.to_foxglove(full, None)
            for p in event.deleted_parameters
            if (full := fgparams.foxglove_name(event.node, p.name)) in subscribed
        ]
        if updates:
            self.server.publish_parameter_values(updates)

    def close(self) -> None:
        """Stop forwarding and the server (called on SIGINT/SIGTERM by executors.spin)."""
        self.forwarder.stop()
        self.server.stop()


def main(args: list[str] | None = None) -> int:
    return spin(FoxgloveBridge, args)


if __name__ == "__main__":
    raise SystemExit(main())
