"""The only places the project reaches into rclpy's private API, each named with the upstream limitation.

Keep this module small: when rclpy grows a public API for one of these, use it and delete the item here.
"""

from __future__ import annotations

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
