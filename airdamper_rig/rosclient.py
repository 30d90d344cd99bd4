"""A foreign rclpy client for command-line verbs: one node in its own context, spun in a background thread.

Used by `airdamper sweep` (and anything else that observes or steers a running graph from outside).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

from airdamper_rig.contract import Qos
from airdamper_rig.net.guard import refuse_off_profile
from airdamper_rig.net.isolation import ensure_dds_isolation

if TYPE_CHECKING:
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.qos import QoSProfile
    from rclpy.subscription import Subscription
    from rclpy.task import Future

T = TypeVar("T")


class RosClient:
    """Context manager owning an rclpy context, a node and a background executor."""

    def __init__(self, node_name: str, *, use_sim_time: bool = False) -> None:
        ensure_dds_isolation()
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter

        from airdamper_rig.nodes.rclpy_adapter import StoppableSpin

        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        try:
            self.node = rclpy.create_node(
                node_name,
                context=self.context,
                parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)],
            )
        except Exception as exc:
            refuse_off_profile(self.context, exc)  # NetError instead, under AIRDAMPER_NET
            raise
        refuse_off_profile(self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._spin = StoppableSpin(self.executor)
        self._thread = threading.Thread(target=self._spin_thread, name=f"{node_name}-spin", daemon=True)
        self._thread.start()
        self._param_clients: dict[str, AsyncParameterClient] = {}
        self._polled: list[Any] = []  # raw subscriptions of subscribe_polled, destroyed at close

    def _spin_thread(self) -> None:
        from rclpy.executors import ExternalShutdownException

        with contextlib.suppress(ExternalShutdownException):
            self._spin.spin()

    def __enter__(self) -> RosClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the spin thread, then the executor, then the node (no use-after-destroy: StoppableSpin)."""
        self._spin.stop()
        self._thread.join(5)
        self.executor.shutdown()
        for handle in self._polled:
            handle.destroy_when_not_in_use()
        self.node.destroy_node()
        self.context.try_shutdown()

    def subscribe(
        self,
        topic: str,
        msg_type: type[T],
        callback: Callable[[T], None],
        qos: Qos | QoSProfile | int = 100,
    ) -> Subscription:
        """Call ``callback`` on the spin thread for each message (``qos``: the contract's, an rclpy profile,
        or a depth)."""
        from airdamper_rig.nodes.qos import qos_profile

        profile = qos_profile(qos) if isinstance(qos, Qos) else qos
        return self.node.create_subscription(msg_type, topic, callback, profile)

    def publishers_of(self, topic: str) -> list[tuple[str, bytes]]:
        """(node name, endpoint gid) of every publisher of ``topic`` that discovery knows."""
        infos = self.node.get_publishers_info_by_topic(topic)
        return [(info.node_name, bytes(info.endpoint_gid)) for info in infos]

    def subscribe_polled(
        self,
        topic: str,
        msg_type: type[T],
        callback: Callable[[T], None],
        period_s: float = 0.1,
        qos: QoSProfile | int = 100,
    ) -> None:
        """Like :meth:`subscribe` for a steady stream that is read, not reacted to: the messages wait in the
        subscription's queue (``qos`` depth: hold more than ``period_s`` of them) and a steady timer hands
        them to ``callback``, oldest first, every ``period_s`` [s]. One executor wake-up per period instead
        of one per message (a 100 Hz topic: 10 instead of 100 a second)."""
        from rclpy.clock import Clock, ClockType
        from rclpy.qos import QoSProfile

        from airdamper_rig.nodes.rclpy_adapter import raw_subscription

        profile = qos if isinstance(qos, QoSProfile) else QoSProfile(depth=qos)
        handle = raw_subscription(self.node, msg_type, topic, profile)
        self._polled.append(handle)

        def drain() -> None:
            while (taken := handle.take_message(msg_type, False)) is not None:
                callback(taken[0])

        self.node.create_timer(period_s, drain, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def parameter_client(self, node_name: str) -> AsyncParameterClient:
        from rclpy.parameter_client import AsyncParameterClient

        if node_name not in self._param_clients:
            self._param_clients[node_name] = AsyncParameterClient(self.node, node_name)
        return self._param_clients[node_name]

    def wait_for(self, future: Future, timeout_s: float) -> Any:
        """Block until a future completed by the background executor is done; TimeoutError otherwise."""
        deadline = time.monotonic() + timeout_s
        while not future.done():
            if time.monotonic() > deadline:
                raise TimeoutError("no answer from the graph in time")
            time.sleep(0.01)
        return future.result()

    def wait_for_subscriber(self, node_name: str, topics: Sequence[str], timeout_s: float) -> None:
        """Block until node ``node_name`` subscribes to every one of ``topics`` (as discovery sees it);
        TimeoutError naming the first topic it is missing on otherwise."""
        deadline = time.monotonic() + timeout_s
        for topic in topics:
            while not any(
                info.node_name == node_name for info in self.node.get_subscriptions_info_by_topic(topic)
            ):
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{node_name} did not subscribe to {topic} within {timeout_s:g} s")
                time.sleep(0.05)

    def wait_for_parameter_services(self, node_name: str, timeout_s: float) -> None:
        client = self.parameter_client(node_name)
        if not client.wait_for_services(timeout_sec=timeout_s):
            raise TimeoutError(f"parameter services of {node_name} are not available")

    def set_parameters(
        self, node_name: str, values: Mapping[str, object], timeout_s: float = 10.0
    ) -> list[str]:
        """Set parameters on a remote node; returns the refusal reasons ('' where accepted), in order."""
        from rclpy.parameter import Parameter

        self.wait_for_parameter_services(node_name, timeout_s)
        params = [Parameter(name, value=value) for name, value in values.items()]
        response = self.wait_for(self.parameter_client(node_name).set_parameters(params), timeout_s)
        return ["" if r.successful else (r.reason or "refused") for r in response.results]

    def dump_parameters(self, node_name: str, timeout_s: float = 10.0) -> dict[str, object]:
        """All parameters of a remote node as {name: python value}."""
        from rclpy.parameter import parameter_value_to_python

        client = self.parameter_client(node_name)
        self.wait_for_parameter_services(node_name, timeout_s)
        names = self.wait_for(client.list_parameters([], 0), timeout_s).result.names
        values = self.wait_for(client.get_parameters(list(names)), timeout_s).values
        return {n: parameter_value_to_python(v) for n, v in sorted(zip(names, values, strict=True))}
