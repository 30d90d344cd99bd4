"""What the three hardware nodes share: a self-activating lifecycle node that owns one BoardDriver, hands its
frames from the read thread to the executor (one executor task per burst), and reports the link on
/diagnostics."""

from __future__ import annotations

import queue
from collections.abc import Sequence
from dataclasses import replace

from rclpy.clock import Clock, ClockType, ROSClock
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from airdamper_rig.contract import Level
from airdamper_rig.devices.clock_mapping import ClockMapper, DeferredClockMapper, TickClock
from airdamper_rig.devices.driver import BoardDriver, DriverStats
from airdamper_rig.devices.link import BOARD_LINK_PARAMETERS, BoardLinkConfig, LinkMonitor
from airdamper_rig.devices.protocol import Command, DeviceFrame, Stop
from airdamper_rig.nodes.common import DeclaredParameters, Diagnostics, reject_non_finite
from airdamper_rig.nodes.rclpy_adapter import on_clock_ticks

STEADY = ClockType.STEADY_TIME


class BoardNode(LifecycleNode):
    """Lifecycle: configure opens the serial port, activate enables publishing and actuators, deactivate sends
    STOP, cleanup/shutdown close the port. With ``autostart`` (default) the node configures and activates
    itself; a supervisor can still drive it through the standard ``~/change_state`` service."""

    def __init__(
        self,
        default_name: str,
        hardware_id: str,
        link: BoardLinkConfig | None = None,
        *,
        stale_timeout_s: float | None = None,
        cli_args: list[str] | None = None,
    ) -> None:
        """``link`` holds the defaults of the link parameters (``stale_timeout_s`` overrides its default);
        ``cli_args`` are node-level ROS arguments (e.g. the rename of a node hosted with others)."""
        super().__init__(default_name, cli_args=cli_args)
        reject_non_finite(self)
        link = link or BoardLinkConfig()
        if stale_timeout_s is not None:
            link = replace(link, stale_timeout_s=stale_timeout_s)
        self.link_parameters = DeclaredParameters(self, BOARD_LINK_PARAMETERS, link)
        if not self.link.port:
            raise ValueError(f"{self.get_name()}: parameter 'port' must name the board's serial device")
        self.active = False
        self.driver: BoardDriver | None = None
        self.diagnostics = Diagnostics(self, hardware_id=f"{hardware_id}@{self.link.port}")
        self._queue: queue.SimpleQueue[tuple[DeviceFrame, float]] = queue.SimpleQueue()
        self._wake_pending = False  # a drain task is queued on the executor and has not started yet
        self._steady = Clock(clock_type=STEADY)
        self._monitor = LinkMonitor()
        self._last_health_ros_ns: int | None = None
        self._health_timer = self.create_timer(1.0, self._health, clock=self._steady)
        self.sim_clock: TickClock | None = None
        if self.link.tick_clock and self.get_parameter("use_sim_time").value:
            self.sim_clock = TickClock()
            on_clock_ticks(self, self.sim_clock.add)

    @property
    def link(self) -> BoardLinkConfig:
        return self.link_parameters.config

    # ---- to be provided by subclasses --------------------------------------------------------------------
    def setup_commands(self) -> Sequence[Command]:
        """Commands sent after every (re)connect (sample rate ...)."""
        return ()

    def on_frame(self, frame: DeviceFrame, stamp_s: float) -> None:
        """Handle one valid frame in the executor thread; ``stamp_s`` is ROS time [s] of the sample."""

    def on_health(self, stats: DriverStats, level: Level, message: str) -> tuple[Level | str, str]:
        """Refine the diagnostic level/message (e.g. the controller's own state)."""
        return level, message

    def make_safe(self) -> None:
        """Put the actuator in its safe state (STOP)."""
        if self.driver is not None:
            self.driver.command(Stop())

    # ---- lifecycle ---------------------------------------------------------------------------------------
    def start(self) -> None:
        """End of the subclass constructor: self-activate when ``autostart``."""
        if self.link.autostart:
            self.trigger_configure()
            self.trigger_activate()

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        mapper = ClockMapper(quantile=self.link.clock_quantile)
        if self.sim_clock is not None:
            mapper = DeferredClockMapper(self.sim_clock)
        self.driver = BoardDriver(
            self.link.port,
            self._push,
            host_time_s=self.ros_time_s,
            setup=self.setup_commands(),
            mapper=mapper,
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
        if self.sim_clock is not None and isinstance(clock, ROSClock) and clock.ros_time_is_active:
            return self.sim_clock.now()
        ns = clock.now().nanoseconds
        return ns * 1e-9 if ns > 0 else None

    def _push(self, frame: DeviceFrame, stamp_s: float) -> None:  # driver read thread
        self._queue.put((frame, stamp_s))
        executor = self.executor
        if not self._wake_pending and executor is not None:  # one wake-up per burst of frames, not per frame
            # A task, not a guard condition: rclpy's EventsExecutor (7.1.6) refuses nodes with guard
            # conditions; create_task is thread-safe on both executors and a raising task stops the spin
            # like a raising callback. Frames pushed before the node is added to an executor wait for the
            # first push after it.
            self._wake_pending = True
            executor.create_task(self._drain)

    def _drain(self) -> None:  # executor thread
        self._wake_pending = False  # before draining: a frame pushed from now on queues another task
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
            self.diagnostics.set(Level.WARN if not self.active else Level.ERROR, "not configured")
            return
        stats = self.driver.stats()
        link_level, link_message, values = self._monitor.update(stats, self.link.stale_timeout_s)
        level, message = self.on_health(stats, link_level, link_message)
        self.diagnostics.set(level, message, active=self.active, **values)
