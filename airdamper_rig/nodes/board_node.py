"""What the three hardware nodes share: a self-activating lifecycle node that owns one BoardDriver, handles
its frames on the driver's read thread, and reports the link on /diagnostics."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Sequence
from dataclasses import replace

from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from airdamper_rig.contract import Level
from airdamper_rig.devices.calibration import CalibrationRecord
from airdamper_rig.devices.clock_mapping import ClockMapper, DeferredClockMapper, TickClock
from airdamper_rig.devices.driver import BoardDriver, DriverStats
from airdamper_rig.devices.link import BOARD_LINK_PARAMETERS, BoardLinkConfig, LinkMonitor
from airdamper_rig.devices.protocol import Command, DeviceFrame, Stop
from airdamper_rig.nodes.diagnostics import Diagnostics
from airdamper_rig.nodes.node_parameters import DeclaredParameters, guard_parameter_sets
from airdamper_rig.nodes.rclpy_adapter import ClockReader

STEADY = ClockType.STEADY_TIME


class BoardNode(LifecycleNode):
    """Lifecycle: configure opens the serial port, activate enables publishing and actuators, deactivate sends
    STOP, cleanup/shutdown close the port. With ``autostart`` (default) the node configures and activates
    itself; a supervisor can still drive it through the standard ``~/change_state`` service.

    Frames are handled on the driver's read thread (``on_frame``), never on the executor: handing each burst
    to the executor cost rclpy a wake-up (wait-set rebuild and dispatch), most of a 250 Hz node's CPU.
    ``frame_lock`` is held while a frame is handled; every executor callback of a subclass that touches what
    ``on_frame`` touches takes it too (re-entrant: a service may set a parameter whose callback takes it). A
    handler that raises makes the actuator safe at once and ends the process from the executor, as an
    exception in an executor callback does (the supervisor restarts it)."""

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
        guard_parameter_sets(self)
        link = link or BoardLinkConfig()
        if stale_timeout_s is not None:
            link = replace(link, stale_timeout_s=stale_timeout_s)
        self.link_parameters = DeclaredParameters(self, BOARD_LINK_PARAMETERS, link)
        if not self.link.port:
            raise ValueError(f"{self.get_name()}: parameter 'port' must name the board's serial device")
        self.active = False
        self.driver: BoardDriver | None = None
        self.calibration_record: CalibrationRecord | None = None  # set by a node whose board is calibrated
        self.diagnostics = Diagnostics(self, hardware_id=f"{hardware_id}@{self.link.port}")
        self.frame_lock = threading.RLock()
        self._handler_failure: Exception | None = None  # raised on the executor by the next health check
        self._steady = Clock(clock_type=STEADY)
        self._monitor = LinkMonitor()
        self._last_health_ros_ns: int | None = None
        self._health_timer = self.create_timer(1.0, self._health, clock=self._steady)
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self.sim_clock: TickClock | None = TickClock() if self.sim_time and self.link.tick_clock else None
        self._last_tick_s: float | None = None  # sim time of the newest /clock [s]
        self._tick_mapper: DeferredClockMapper | None = None  # the driver's, on sim time with tick_clock
        on_board_clock = self._on_board_clock if self.sim_clock is not None else None
        # None on the wall clock
        self._clock_reader = ClockReader.take_over(self, self._on_clock_tick, on_board_clock)

    @property
    def link(self) -> BoardLinkConfig:
        return self.link_parameters.config

    # ---- to be provided by subclasses --------------------------------------------------------------------
    def setup_commands(self) -> Sequence[Command]:
        """Commands sent after every (re)connect (sample rate ...)."""
        return ()

    def on_frame(self, frame: DeviceFrame, stamp_s: float) -> None:
        """Handle one valid frame (driver read thread, ``frame_lock`` held); ``stamp_s`` is the ROS time [s]
        of the sample."""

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
            mapper = self._tick_mapper = DeferredClockMapper(self.sim_clock)
        self.driver = BoardDriver(
            self.link.port,
            self._handle_frame,
            host_time_s=self.ros_time_s,
            setup=self.setup_commands(),
            mapper=mapper,
            on_connect=self._on_connect,
            read_batch_s=self.link.read_batch_s,
        ).start()
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        with self.frame_lock:
            self.make_safe()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()
        return super().on_shutdown(state)

    def close(self) -> None:
        """Stop the actuator and release the port, then end the /clock thread (also called by ``spin`` at
        exit, before the node is destroyed: no thread of the node may be inside rcl while it is)."""
        self.active = False
        if self.driver is not None:
            with self.frame_lock:  # not around close(): it joins the read thread, which may wait for the lock
                self.make_safe()
            self.driver.close()
            self.driver = None
        if self._clock_reader is not None:
            self._clock_reader.stop()

    # ---- plumbing ----------------------------------------------------------------------------------------
    def ros_time_s(self) -> float | None:
        """Node time [s]: system time, or on sim time the last /clock tick (with ``tick_clock``: advanced
        from it at the observed rate); None before the first /clock. Called by the driver's read thread for
        every read, so it reads Python state only (no rclpy Clock call, no lock shared with the executor)."""
        if not self.sim_time:
            return time.time()
        if self.sim_clock is not None:
            return self.sim_clock.now()
        return self._last_tick_s

    def _on_clock_tick(self, t_s: float, reference_s: float) -> None:  # clock thread, each /clock
        self._last_tick_s = t_s
        if self.sim_clock is not None:
            self.sim_clock.add(t_s, reference_s)

    def _on_board_clock(self, port: str, counter_us: int, sim_s: float) -> None:  # clock thread
        """The sim plant's exact counter of the board on ``port`` at sim time ``sim_s``: ours enters the
        clock mapping (DeferredClockMapper.add_reference)."""
        mapper = self._tick_mapper
        if mapper is not None and port == self.link.port:
            mapper.add_reference(counter_us, sim_s)

    def _on_connect(self) -> None:  # driver read thread, after each (re)connect
        """A new connection may be a new sim plant whose /clock started again from 0: forget the old ticks
        (frames stay unclocked until a newer tick)."""
        self._last_tick_s = None  # tick_clock off: no stamp from the old run's last tick
        if self.sim_clock is not None:
            self.sim_clock.restart(time.time())

    def _handle_frame(self, frame: DeviceFrame, stamp_s: float) -> None:  # driver read thread
        if self._handler_failure is not None:
            return  # the process is ending: no frame is handled after a failure
        try:
            with self.frame_lock:
                self.on_frame(frame, stamp_s)
        except Exception as exc:
            self._handler_failure = exc
            with contextlib.suppress(Exception), self.frame_lock:
                self.make_safe()

    def _health(self) -> None:
        if self._handler_failure is not None:
            raise RuntimeError(f"{self.get_name()}: frame handler failed") from self._handler_failure
        with self.frame_lock:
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
        if self._tick_mapper is not None:  # sim time: the exact board-clock pairs taken and dropped
            values["clock_references"] = self._tick_mapper.references_accepted
            values["clock_references_rejected"] = self._tick_mapper.references_rejected
        level, message = self.on_health(stats, link_level, link_message)
        record = self.calibration_record
        if record is not None:
            values["calibration_date"] = record.date or "none (datasheet values)"
            problem = record.problem(str(values.get("board_idn", "")), self.link.port, time.time())
            if problem and Level(level) is Level.OK:
                level, message = Level.WARN, problem
        self.diagnostics.set(level, message, active=self.active, **values)
