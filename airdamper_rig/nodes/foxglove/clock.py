"""The bridge's node clock: /clock taken over on the forwarding thread (sim time), broadcast to clients."""

from __future__ import annotations

import time

from rclpy.clock import ROSClock
from rclpy.node import Node

from airdamper_rig.bag.types import message_class
from airdamper_rig.contract import CLOCK
from airdamper_rig.nodes.foxglove.forwarder import Forwarder
from airdamper_rig.nodes.rclpy_adapter import (
    Taken,
    clock_tick_qos,
    on_this_clock_ns,
    set_clock_ns,
    take_over_clock,
)
from airdamper_rig.view.schemas import cdr_stamp_ns


class BridgeClock:
    """The node clock as the bridge uses it: log times of unstamped messages and the time broadcast."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self._sim_stamp_ns: int | None = None  # the newest /clock tick (take-over), and the one last set
        self._set_stamp_ns: int | None = None
        self._sim_offset_ns: int | None = None  # sim time minus system time at that tick's receipt

    def take_over(self, forwarder: Forwarder) -> None:
        """On sim time, read /clock on the forwarding thread instead of through rclpy's TimeSource (whose
        executor subscription was most of the bridge's idle CPU). Each batch's newest tick (the subscription
        keeps only that one) gives the sim time and its offset from the tick's receipt; the node clock is set
        to it once per ``time_period_s``, before the time broadcast (a set costs about 60 us here)."""
        if take_over_clock(self._node) is None:
            return

        def on_clock(taken: Taken) -> None:
            data, received_ns = taken[-1]
            stamp = cdr_stamp_ns(data)
            if stamp is not None:
                self._sim_stamp_ns = stamp
                self._sim_offset_ns = stamp - on_this_clock_ns(received_ns, time.time_ns())

        forwarder.add("node clock", CLOCK.name, message_class(CLOCK.type), clock_tick_qos(), on_clock)

    def offset_ns(self, wall_ns: int) -> int:
        """Node clock minus this host's system clock [ns]: a receipt time plus this is the node time then.
        On the /clock take-over it comes from the newest tick's stamp and receipt; otherwise from now()."""
        if self._sim_offset_ns is not None:
            return self._sim_offset_ns
        return int(self._node.get_clock().now().nanoseconds) - wall_ns

    def now_ns(self) -> int:
        """On the forwarding thread, every ``time_period_s``: the node clock set from /clock (on the
        take-over), then its time [ns] (0 before sim time started)."""
        clock = self._node.get_clock()
        stamp = self._sim_stamp_ns
        if isinstance(clock, ROSClock) and stamp is not None and stamp != self._set_stamp_ns:
            set_clock_ns(clock, stamp)
            self._set_stamp_ns = stamp
        return int(clock.now().nanoseconds)
