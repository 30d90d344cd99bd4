"""What the three hardware nodes share: a self-activating lifecycle node that owns one BoardDriver, hands its
frames from the read thread to the executor (guard condition), and reports the link on /diagnostics."""

from __future__ import annotations

import queue
import time
from collections.abc import Sequence

from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg

from airdamper_rig.devices.clock_mapping import ClockMapper, DeferredClockMapper, TickClock
from airdamper_rig.devices.driver import BoardDriver, DriverStats
from airdamper_rig.devices.protocol import Command, DeviceFrame, Stop
from airdamper_rig.nodes.common import Diagnostics, declare, reject_non_finite

STEADY = ClockType.STEADY_TIME


class BoardNode(LifecycleNode):
    """Lifecycle: configure opens the serial port, activate enables publishing and actuators, deactivate sends
    STOP, cleanup/shutdown close the port. With ``autostart`` (default) the node configures and activates
    itself; a supervisor can still drive it through the standard ``~/change_state`` service."""

    def __init__(self, default_name: str, hardware_id: str, stale_timeout_s: float = 1.0) -> None:
        super().__init__(default_name)
        self.port: str = declare(
            self, "port", "", "serial device path or pyserial URL of the board", read_only=True
        )
        self.autostart: bool = declare(
            self,
            "autostart",
            True,
            "configure and activate at start-up (else wait for ~/change_state)",
            read_only=True,
        )
        self.stale_timeout_s: float = declare(
            self,
            "stale_timeout_s",
            stale_timeout_s,
            "no frame for this long [s, steady clock] = stale",
            minimum=0.05,
            maximum=60.0,
        )
        self.clock_quantile: float = declare(
            self, "clock_quantile", 0.01,
            "quantile of (receipt - device) time per bucket used for the device clock mapping: low (0.01) "
            "for hardware latency with a sharp floor, higher (0.25) for sim time that advances in steps",
            minimum=0.0, maximum=0.9, read_only=True,
        )  # fmt: skip
        self.tick_clock: bool = declare(
            self, "tick_clock", True,
            "on sim time, read each receipt's time off the /clock ticks by their source timestamps (the "
            "first tick published after it) instead of the node clock (the last tick received)",
            read_only=True,
        )  # fmt: skip
        reject_non_finite(self)
        if not self.port:
            raise ValueError(f"{self.get_name()}: parameter 'port' must name the board's serial device")
        self.active = False
        self.driver: BoardDriver | None = None
        self.diagnostics = Diagnostics(self, hardware_id=f"{hardware_id}@{self.port}")
        self._queue: queue.SimpleQueue[tuple[DeviceFrame, float]] = queue.SimpleQueue()
        self._wake = self.create_guard_condition(self._drain)
        self._steady = Clock(clock_type=STEADY)
        self._last_stats: DriverStats | None = None
        self._last_health_ros_ns: int | None = None
        self._health_timer = self.create_timer(1.0, self._health, clock=self._steady)
        self.sim_clock: TickClock | None = None
        if self.tick_clock and self.get_parameter("use_sim_time").value:
            self.sim_clock = TickClock()
            self._hook_clock_subscription()

    # ---- to be provided by subclasses --------------------------------------------------------------------
    def setup_commands(self) -> Sequence[Command]:
        """Commands sent after every (re)connect (sample rate ...)."""
        return ()

    def on_frame(self, frame: DeviceFrame, stamp_s: float) -> None:
        """Handle one valid frame in the executor thread; ``stamp_s`` is ROS time [s] of the sample."""

    def on_health(self, stats: DriverStats, level: str, message: str) -> tuple[str, str]:
        """Refine the diagnostic level/message (e.g. the controller's own state)."""
        return level, message

    def make_safe(self) -> None:
        """Put the actuator in its safe state (STOP)."""
        if self.driver is not None:
            self.driver.set_keepalive(Stop())
            self.driver.send(Stop())

    # ---- lifecycle ---------------------------------------------------------------------------------------
    def start(self) -> None:
        """End of the subclass constructor: self-activate when ``autostart``."""
        if self.autostart:
            self.trigger_configure()
            self.trigger_activate()

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        mapper = ClockMapper(quantile=self.clock_quantile)
        if self.sim_clock is not None:
            mapper = DeferredClockMapper(self.sim_clock)
        self.driver = BoardDriver(
            self.port, self._push, host_time_s=self.ros_time_s, setup=self.setup_commands(), mapper=mapper
        ).start()
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.make_safe()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()
        return super().on_shutdown(state)

    def close(self) -> None:
        """Stop the actuator and release the port (also called by ``spin`` at exit)."""
        self.active = False
        if self.driver is not None:
            self.make_safe()
            self.driver.close()
            self.driver = None

    # ---- plumbing ----------------------------------------------------------------------------------------
    def ros_time_s(self) -> float | None:
        """Node time [s] (sim time when use_sim_time, then advanced from the last /clock tick at the observed
        rate when ``tick_clock``); None before the first /clock message. Driver read thread."""
        clock = self.get_clock()
        if self.sim_clock is not None and clock.ros_time_is_active:
            return self.sim_clock.now()
        ns = clock.now().nanoseconds
        return ns * 1e-9 if ns > 0 else None

    def _hook_clock_subscription(self) -> None:
        """Share the time source's /clock subscription (no extra callbacks per tick); else add one."""
        time_source = getattr(self, "_time_source", None)
        sub = getattr(time_source, "_clock_sub", None)
        if sub is None:
            qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
            self.create_subscription(ClockMsg, "/clock", self._on_clock, qos)
            return
        set_time = sub.callback

        def on_tick(msg: ClockMsg, info: dict) -> None:
            set_time(msg)
            self._on_clock(msg, info)

        sub.callback = on_tick  # a two-argument callback also gets the message info

    def _on_clock(self, msg: ClockMsg, info: dict) -> None:  # executor thread
        # The publisher's source timestamp is when the tick was published, the same for every subscriber
        # (receipt times differ per process by ms). The receipt time is the fallback when the rmw gives no
        # source time or it is not on this host's system clock (a publisher on another machine).
        received_ns = info.get("received_timestamp") or time.time_ns()
        source_ns = info.get("source_timestamp") or 0
        reference_ns = source_ns if 0 <= received_ns - source_ns < 1_000_000_000 else received_ns
        self.sim_clock.add(msg.clock.sec + 1e-9 * msg.clock.nanosec, reference_ns * 1e-9)

    def _push(self, frame: DeviceFrame, stamp_s: float) -> None:  # driver read thread
        self._queue.put((frame, stamp_s))
        self._wake.trigger()

    def _drain(self) -> None:  # executor thread
        while True:
            try:
                frame, stamp = self._queue.get_nowait()
            except queue.Empty:
                return
            self.on_frame(frame, stamp)

    def _health(self) -> None:
        self._update_health()
        # Diagnostics publishes on the node clock; if sim time stopped (no /clock), publish from here so a
        # dead plant or a stale board is still reported.
        ros_ns = self.get_clock().now().nanoseconds
        if ros_ns == self._last_health_ros_ns:
            self.diagnostics.publish()
        self._last_health_ros_ns = ros_ns

    def _update_health(self) -> None:
        if self.driver is None:
            self.diagnostics.set("WARN" if not self.active else "ERROR", "not configured")
            return
        stats = self.driver.stats()
        previous, self._last_stats = self._last_stats, stats
        level, message = link_health(stats, previous, self.stale_timeout_s)
        level, message = self.on_health(stats, level, message)
        self.diagnostics.set(
            level,
            message,
            port=stats.port,
            connected=stats.connected,
            active=self.active,
            rate_hz=0.0 if previous is None else float(stats.samples - previous.samples),
            samples=stats.samples,
            sequence_gaps=stats.dropped,
            parse_errors=stats.parse_error_count,
            **{f"parse_errors.{k}": v for k, v in stats.parse_errors.items()},
            reconnects=stats.reconnects,
            restarts=stats.restarts,
            clock_resets=stats.clock_resets,
            unclocked=stats.unclocked,
            seconds_since_data=round(stats.seconds_since_data, 3),
            last_error=stats.last_error,
            last_nak=stats.last_nak,
            last_fault=stats.last_fault,
            board=stats.identity.name if stats.identity else "",
        )


def link_health(stats: DriverStats, previous: DriverStats | None, stale_timeout_s: float) -> tuple[str, str]:
    """Level and message for a link, from the stats now and one period ago."""
    if not stats.connected:
        return "ERROR", f"board not connected ({stats.last_error or 'opening'}); retrying"
    if stats.seconds_since_data > stale_timeout_s:
        return "ERROR", f"stale: no frame for {stats.seconds_since_data:.1f} s"
    if previous is not None:
        new_errors = stats.parse_error_count - previous.parse_error_count
        new_gaps = stats.dropped - previous.dropped
        if stats.unclocked > previous.unclocked and stats.samples == previous.samples:
            return "WARN", "no ROS time yet (use_sim_time and no /clock): frames cannot be stamped"
        if new_errors > 0:
            return (
                "WARN",
                f"{new_errors} corrupt lines in the last period ({stats.last_parse_error}); discarded",
            )
        if new_gaps > 0:
            return "WARN", f"{new_gaps} samples lost (sequence gaps) in the last period"
        if stats.last_nak and stats.last_nak != previous.last_nak:
            return "WARN", f"board refused a command: {stats.last_nak}"
    return "OK", "streaming"
