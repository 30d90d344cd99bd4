"""The only places the project reaches into rclpy's private API, each named with the upstream limitation.

Keep this module small: when rclpy grows a public API for one of these, use it and delete the item here.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

from rclpy.clock import ROSClock
from rclpy.clock_type import ClockType
from rclpy.executors import Executor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import TimeReference

from airdamper_rig.contract import CLOCK, NS_PER_S, SIM_BOARD_CLOCK
from airdamper_rig.view.schemas import cdr_time_ns

# rclpy 7.1.6 raises its C extension's RCLError (e.g. publishing on a context that Ctrl-C just shut down, an
# unparsable --ros-args at init) but exports it from no public module; rclpy itself uses this same import.
RCLError: type[Exception] = rclpy_implementation.RCLError


class StoppableSpin:
    """Spins an executor until its context shuts down or :meth:`stop` is called, from any thread. Stop the
    spin and join its thread before ``executor.shutdown()``: rclpy 7.1.6's ``Executor.shutdown()`` destroys
    the executor's guard condition at once, even while another thread spins it, so a callback then fails
    with InvalidHandle ("destruction was requested"). ``Executor.wake()`` does not end a wait for work; a
    task does, so :meth:`stop` queues an empty one."""

    def __init__(self, executor: Executor) -> None:
        self.executor = executor
        self._stopped = False

    def spin(self) -> None:
        while self.executor.context.ok() and not self._stopped:
            self.executor.spin_once()

    def stop(self) -> None:
        if not self._stopped:
            self._stopped = True
            self.executor.create_task(_nothing)


def _nothing() -> None:
    """The task that ends a StoppableSpin's wait."""


def take_over_clock(node: Node) -> ROSClock | None:
    """The one way a sim-time node reads /clock itself instead of through rclpy's TimeSource.

    rclpy's TimeSource subscribes /clock on the node's executor: at the sim's 50 Hz (more when the sim runs
    faster) that is one executor wake-up, a wait-set rebuild over every entity of the node, per tick, most
    of what an otherwise idle sim-time node spends. This removes that subscription and returns the node's
    ROSClock; the caller reads /clock where it already waits or polls (a :class:`RawWaitSet` or a raw
    subscription with :func:`clock_tick_qos`) and sets the clock from the ticks (:func:`set_sim_time`, or
    :func:`set_clock_ns`). None (nothing changed) when the node is not on sim time.
    """
    clock = node.get_clock()
    if not (isinstance(clock, ROSClock) and clock.ros_time_is_active):
        return None
    _detach_clock_subscription(node)  # False on another rclpy: its TimeSource sets the clock as well
    return clock


def clock_tick_qos(depth: int = 1) -> QoSProfile:
    """The QoS of a taken-over /clock subscription: best effort, the newest ``depth`` ticks (1: only the
    newest matters; a reader that reports every tick keeps a burst's)."""
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT)


def _detach_clock_subscription(node: Node) -> bool:
    """Remove the /clock subscription of the node's TimeSource; True when there was one to remove.

    rclpy 7.1.6's TimeSource keeps it in the private ``_clock_sub``. False (nothing changed) when the node
    is not on sim time or the attribute is missing (another rclpy).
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
        self._wait_set: Any = None  # _rclpy.WaitSet, reused while the number of subscriptions stays
        self._wait_set_size = 0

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
        """Wait for a message on any subscription, a ``wake`` or the timeout; True when data is there.

        The rcl wait set is made once per set of subscriptions and refilled per wait (making it each time
        was more than half of the cost of a wait)."""
        subs = [handle for handle, _ in self._subs.values()]
        with contextlib.ExitStack() as stack:
            for entity in [self._context.handle, self._guard.handle, *subs]:
                stack.enter_context(entity)
            if self._wait_set is None or self._wait_set_size != len(subs):
                self._wait_set = rclpy_implementation.WaitSet(len(subs), 1, 0, 0, 0, 0, self._context.handle)
                self._wait_set_size = len(subs)
            wait_set = self._wait_set
            wait_set.clear_entities()
            for handle in subs:
                wait_set.add_subscription(handle)
            wait_set.add_guard_condition(self._guard.handle)
            wait_set.wait(max(int(timeout_s * 1e9), 0))
            return bool(wait_set.get_ready_entities("subscription"))

    def take(self, key: str) -> Taken:
        """Every message the subscription holds now with its receipt time [ns] (an empty subscription costs
        about 1 us)."""
        return [(data, info.get("received_timestamp", 0)) for data, info in self.take_with_info(key)]

    def take_with_info(self, key: str) -> list[tuple[bytes, dict[str, Any]]]:
        """Every message the subscription holds now with its whole MessageInfo (source and receipt
        timestamps [ns]), oldest first."""
        handle, msg_class = self._subs[key]
        take_message = handle.take_message
        taken: list[tuple[bytes, dict[str, Any]]] = []
        while (message := take_message(msg_class, True)) is not None:
            taken.append((message[0], message[1]))
        return taken

    def destroy(self) -> None:
        for key in self.keys():
            self.unsubscribe(key)
        if self._wait_set is not None:
            self._wait_set.destroy_when_not_in_use()
            self._wait_set = None


ClockTick = Callable[[float, float], None]
"""Called per /clock tick with (sim time [s], the tick's source time on this host's system clock [s])."""
BoardClock = Callable[[str, int, float], None]
"""Called per /sim/board_clock pair with (board port, its counter [us, wrapped at 2^32], sim time [s])."""


def on_this_clock_ns(stamp_ns: int, reference_ns: int) -> int:
    """``stamp_ns`` when it is plausibly on this host's system clock (at most 1 s before ``reference_ns``, a
    time on that clock), else ``reference_ns``: an rmw timestamp may be missing (0) or from another host."""
    return stamp_ns if 0 <= reference_ns - stamp_ns < NS_PER_S else reference_ns


def tick_reference_s(info: dict[str, Any]) -> float:
    """When a /clock tick was published, on this host's system clock [s].

    The source timestamp is the same for every subscriber (receipt times differ per process by ms); the
    receipt time is the fallback when the rmw gives no source time or it is not on this host's system clock
    (a publisher on another machine)."""
    received_ns = info.get("received_timestamp") or time.time_ns()
    return 1e-9 * on_this_clock_ns(info.get("source_timestamp") or 0, received_ns)


class ClockReader:
    """A sim-time node's /clock read on a thread of its own instead of on its executor.

    rclpy's TimeSource subscribes /clock on the node's executor: at the sim's 50 Hz that is one executor
    wake-up (a wait-set rebuild over every entity of the node) per tick, most of what a sim-time node spends
    beyond its own messages. This thread waits on /clock alone (a :class:`RawWaitSet`), sets the node's
    ROSClock from each tick (``set_ros_time_override``, public API; rcl's time-jump callback wakes the
    executor for the ROS-time timers that came due, as it does under the TimeSource), then calls ``on_tick``
    with the tick's sim time and source time (:func:`tick_reference_s`). With ``on_board_clock`` it also
    reads the sim plant's exact board-counter pairs (/sim/board_clock, a few per plant second). Ends with
    the context (its ``on_shutdown``) or :meth:`stop`.
    """

    def __init__(
        self,
        node: Node,
        clock: ROSClock,
        on_tick: ClockTick | None = None,
        on_board_clock: BoardClock | None = None,
    ) -> None:
        self._node, self._clock, self._on_tick = node, clock, on_tick
        self._on_board_clock = on_board_clock
        self._stop = threading.Event()
        self._waitset = RawWaitSet(node)
        self._waitset.subscribe("clock", CLOCK.name, ClockMsg, clock_tick_qos(10))  # every tick of a burst
        if on_board_clock is not None:
            qos = QoSProfile(depth=SIM_BOARD_CLOCK.qos.depth, reliability=ReliabilityPolicy.BEST_EFFORT)
            self._waitset.subscribe("board_clock", SIM_BOARD_CLOCK.name, TimeReference, qos)
        node.context.on_shutdown(self.stop)
        self._thread = threading.Thread(target=self._run, name=f"{node.get_name()}-clock", daemon=True)
        self._thread.start()

    @classmethod
    def take_over(
        cls, node: Node, on_tick: ClockTick | None = None, on_board_clock: BoardClock | None = None
    ) -> ClockReader | None:
        """Move the node's /clock off its executor; None (nothing changed) when it is not on sim time."""
        clock = take_over_clock(node)
        return None if clock is None else cls(node, clock, on_tick, on_board_clock)

    def stop(self) -> None:
        """End the thread and wait for it (thread-safe; also run at the context's shutdown, so that no
        thread is inside rcl when the process exits)."""
        self._stop.set()
        self._waitset.wake()
        if threading.current_thread() is not self._thread:
            self._thread.join(2.0)

    def _run(self) -> None:
        # Never Context.ok() here: the context's shutdown holds its lock while it runs stop(), which joins
        # this thread; the stop flag alone ends the loop.
        try:
            while not self._stop.is_set():
                if self._waitset.wait(1.0):
                    self._handle(self._waitset.take_with_info("clock"))
                    if self._on_board_clock is not None:
                        self._handle_board_clocks(self._waitset.take("board_clock"), self._on_board_clock)
        except Exception as exc:  # an RCLError during the context's shutdown is the normal way out
            if not self._stop.wait(0.5):
                self._node.get_logger().error(f"/clock reader stopped: {type(exc).__name__}: {exc}")
        finally:
            self._waitset.destroy()

    def _handle(self, ticks: list[tuple[bytes, dict[str, Any]]]) -> None:
        for data, info in ticks:
            t_ns = set_sim_time(self._clock, data)
            if t_ns is not None and self._on_tick is not None:
                self._on_tick(t_ns * 1e-9, tick_reference_s(info))

    @staticmethod
    def _handle_board_clocks(pairs: Taken, on_board_clock: BoardClock) -> None:
        for data, _ in pairs:
            msg = deserialize_message(data, TimeReference)
            counter_us = msg.time_ref.sec * 1_000_000 + msg.time_ref.nanosec // 1000
            sim_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            on_board_clock(msg.source, counter_us, sim_s)


def set_sim_time(clock: ROSClock, tick: bytes) -> int | None:
    """Set a ROSClock from one serialized /clock tick (public ``set_ros_time_override``; rcl's time-jump
    callback wakes the executor for the ROS-time timers that came due); its time [ns], None when it holds
    none (the clock is not changed)."""
    t_ns = cdr_time_ns(tick)
    if t_ns is not None:
        set_clock_ns(clock, t_ns)
    return t_ns


def set_clock_ns(clock: ROSClock, t_ns: int) -> None:
    """Set a taken-over ROSClock to ``t_ns`` [ns] of sim time (public ``set_ros_time_override``)."""
    clock.set_ros_time_override(Time(nanoseconds=t_ns, clock_type=ClockType.ROS_TIME))
