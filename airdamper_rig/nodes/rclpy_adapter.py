"""The only places the project reaches into rclpy's private API, each named with the upstream limitation.

Keep this module small: when rclpy grows a public API for one of these, use it and delete the item here.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg

# rclpy 7.1.6 raises its C extension's RCLError (e.g. publishing on a context that Ctrl-C just shut down, an
# unparsable --ros-args at init) but exports it from no public module; rclpy itself uses this same import.
RCLError: type[Exception] = rclpy_implementation.RCLError

ClockTick = Callable[[float, float], None]
"""Called per /clock tick with (sim time [s], the tick's source time on this host's system clock [s])."""


def on_clock_ticks(node: Node, on_tick: ClockTick) -> None:
    """Call ``on_tick`` for every /clock message the node receives, with the publisher's source timestamp.

    rclpy's TimeSource (7.1.6, time_source.py) keeps its /clock subscription in the private ``_clock_sub``
    and offers no hook on it, and its callback drops the MessageInfo. Rather than a second /clock
    subscription (one more callback per tick in every node), the TimeSource's own subscription is shared: its
    callback is wrapped so the clock is set as before and ``on_tick`` sees the tick with its message info. If
    that private attribute is missing (another rclpy), a separate subscription is made.
    """

    def tick(msg: ClockMsg, info: dict[str, Any]) -> None:
        # The source timestamp is when the tick was published, the same for every subscriber (receipt times
        # differ per process by ms); the receipt time is the fallback when the rmw gives no source time or it
        # is not on this host's system clock (a publisher on another machine).
        received_ns = info.get("received_timestamp") or time.time_ns()
        source_ns = info.get("source_timestamp") or 0
        reference_ns = source_ns if 0 <= received_ns - source_ns < 1_000_000_000 else received_ns
        on_tick(msg.clock.sec + 1e-9 * msg.clock.nanosec, reference_ns * 1e-9)

    sub = getattr(getattr(node, "_time_source", None), "_clock_sub", None)
    if sub is None:
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        # rclpy hands a two-argument callback the MessageInfo too (subscription.py); its annotation says one
        node.create_subscription(ClockMsg, "/clock", tick, qos)  # type: ignore[arg-type]
        return
    set_time = sub.callback

    def shared(msg: ClockMsg, info: dict[str, Any]) -> None:
        set_time(msg)
        tick(msg, info)

    sub.callback = shared  # a two-argument callback also gets the message info


def detach_clock_subscription(node: Node) -> bool:
    """Remove the /clock subscription of the node's TimeSource; True when there was one to remove.

    rclpy 7.1.6's TimeSource keeps it in the private ``_clock_sub`` and runs it on the node's executor, whose
    per-message cost at the sim's 100 Hz clock is most of what an otherwise idle node spends. A node that
    reads /clock cheaper elsewhere sets its ROSClock itself (``set_ros_time_override``, public) after this.
    False (nothing changed) when the node is not on sim time or the attribute is missing (another rclpy).
    """
    source = getattr(node, "_time_source", None)
    sub = getattr(source, "_clock_sub", None)
    if source is None or sub is None or not source.ros_time_is_active:
        return False
    node.destroy_subscription(sub)
    source._clock_sub = None
    return True


def raw_subscription(node: Node, msg_class: Any, topic: str, qos: QoSProfile) -> Any:
    """An rcl subscription that no executor waits on: ``handle.take_message(msg_class, raw)`` gives
    (message or CDR bytes, message info) or None. rclpy 7.1.6 has no public subscription without an
    executor callback; this is the call its own ``wait_for_message`` makes. Destroy with
    ``handle.destroy_when_not_in_use()``."""
    from rclpy.type_support import check_is_valid_msg_type

    check_is_valid_msg_type(msg_class)  # also loads the type support
    with node.handle:
        return rclpy_implementation.Subscription(node.handle, msg_class, topic, qos.get_c_qos_profile())


Taken = list[tuple[bytes, int]]
"""Messages taken from one raw subscription, oldest first: (serialized CDR, receipt time on this host's system
clock [ns], 0 when the rmw gives none)."""


class RawWaitSet:
    """Raw subscriptions that no executor sees, their serialized messages taken in bulk (polled, or waited on
    as one set).

    rclpy 7.1.6 has no public way to wait on or take from subscriptions outside an executor; this uses the
    calls its own ``wait_for_message`` makes (``_rclpy.WaitSet``, ``_rclpy.Subscription``). The executor's
    per-message task scheduling and wait-set rebuild over all of a node's entities cost several times what
    forwarding a message does. One thread owns the set (subscribe, unsubscribe, wait, take); ``wake`` may be
    called from any thread.
    """

    def __init__(self, node: Node) -> None:
        from rclpy.guard_condition import GuardCondition

        self._node = node
        self._context = node.context
        self._guard = GuardCondition(None, None, context=self._context)
        self._subs: dict[str, tuple[Any, Any]] = {}  # key -> (_rclpy.Subscription, message class)

    def ok(self) -> bool:
        return bool(self._context.ok())

    def wake(self) -> None:
        """End a wait early (thread-safe)."""
        self._guard.trigger()

    def subscribe(self, key: str, topic: str, msg_class: Any, qos: QoSProfile) -> None:
        """A raw subscription of ``topic`` under ``key`` (replacing what had that key)."""
        self.unsubscribe(key)
        self._subs[key] = (raw_subscription(self._node, msg_class, topic, qos), msg_class)

    def unsubscribe(self, key: str) -> None:
        old = self._subs.pop(key, None)
        if old is not None:
            old[0].destroy_when_not_in_use()

    def keys(self) -> list[str]:
        return list(self._subs)

    def wait(self, timeout_s: float) -> bool:
        """Wait for a message on any subscription, a ``wake`` or the timeout; True when data is there."""

        subs = [handle for handle, _ in self._subs.values()]
        with contextlib.ExitStack() as stack:
            for entity in [self._context.handle, self._guard.handle, *subs]:
                stack.enter_context(entity)
            wait_set = rclpy_implementation.WaitSet(len(subs), 1, 0, 0, 0, 0, self._context.handle)
            wait_set.clear_entities()
            for handle in subs:
                wait_set.add_subscription(handle)
            wait_set.add_guard_condition(self._guard.handle)
            wait_set.wait(max(int(timeout_s * 1e9), 0))
            return bool(wait_set.get_ready_entities("subscription"))

    def take(self, key: str) -> Taken:
        """Every message the subscription holds now (an empty subscription costs about 1 us)."""
        handle, msg_class = self._subs[key]
        take_message = handle.take_message
        taken: Taken = []
        while (message := take_message(msg_class, True)) is not None:
            taken.append((message[0], message[1].get("received_timestamp", 0)))
        return taken

    def destroy(self) -> None:
        for key in self.keys():
            self.unsubscribe(key)
