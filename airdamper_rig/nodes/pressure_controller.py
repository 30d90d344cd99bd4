"""pressure_controller: target_zeta_a -> pressure setpoint (model inversion) -> the pressure loop
(control/pressure_loop.py: valve-limited transfers, the holding PID, the tank gas temperature observer and the
transducer-independent safety rules) -> valve command to the pressure board. The board reports raw ADC counts;
the node applies the transducer calibration (``pa_per_count``, ``zero_pa``), and everything downstream, the
safety rules included, sees the calibrated pressure. Every decision lives in the loop; this node wires it to
ROS and reports it: the damper's k and zeta_a at the observed gas temperature, and each pressure step's time
beside its valve-limited time."""

from __future__ import annotations

import math
import time
from typing import TypeVar

from rclpy.publisher import Publisher
from sensor_msgs.msg import FluidPressure
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from airdamper_rig.contract import (
    DAMPER_GAS_TEMPERATURE,
    DAMPER_K,
    DAMPER_PRESSURE,
    DAMPER_PRESSURE_FILTERED,
    DAMPER_PRESSURE_SETPOINT,
    DAMPER_VALVE_COMMAND,
    DAMPER_ZETA_A,
    Topic,
)
from airdamper_rig.control.frame_silence import FrameSilence
from airdamper_rig.control.pressure_loop import (
    PRESSURE_CONTROLLER_PARAMETERS,
    LoopState,
    PressureControllerConfig,
    PressureLoop,
    target_refusal,
)
from airdamper_rig.devices.calibration import (
    CALIBRATION_RECORD_PARAMETERS,
    PRESSURE_CALIBRATION_PARAMETERS,
    CalibrationRecord,
    PressureCalibration,
)
from airdamper_rig.devices.driver import DriverStats
from airdamper_rig.devices.protocol import Command, DeviceFrame, PressureSample, SetRate, SetValve
from airdamper_rig.model.damper import PressureScaling
from airdamper_rig.model.thermal import warm_operating_point
from airdamper_rig.nodes.board_node import BoardNode
from airdamper_rig.nodes.executors import spin
from airdamper_rig.nodes.node_parameters import DeclaredParameters, declare_parameters, declare_rig_geometry
from airdamper_rig.nodes.qos import qos_profile
from airdamper_rig.nodes.serialized import PatchedMessage

T = TypeVar("T")
DETACHED_MESSAGE = "damper detached: no pressure control, valve closed"


class PressureController(BoardNode):
    def __init__(self, cli_args: list[str] | None = None) -> None:
        super().__init__(
            "pressure_controller", hardware_id="pressure_board", stale_timeout_s=0.5, cli_args=cli_args
        )
        self.geometry = declare_rig_geometry(self)
        # the node's own check (the reachable interval) runs before the NaN check: a NaN target names it too
        self.parameters = DeclaredParameters(
            self,
            PRESSURE_CONTROLLER_PARAMETERS,
            PressureControllerConfig.for_rig(self.geometry),
            check=lambda values: target_refusal(self.geometry, values),
            on_change=self._on_change,
        )
        self.transducer = declare_parameters(self, PRESSURE_CALIBRATION_PARAMETERS, PressureCalibration())
        self.calibration_record = declare_parameters(self, CALIBRATION_RECORD_PARAMETERS, CalibrationRecord())
        self.plan = self.config.plan(self.geometry)
        self.loop = PressureLoop(self.config, self.plan.pressure_pa)
        self._silence = FrameSilence(self.sim_time)  # plant time on sim time, steady clock on hardware
        self._silence.frame(time.monotonic(), None)
        self._reported_state = self.loop.state
        self._worst_lag_s = 0.0  # the latest frame handled since the last health report [s after its stamp]

        def publisher(msg_type: type[T], topic: Topic) -> Publisher:  # on the contract's name and QoS
            return self.create_publisher(msg_type, topic.name, qos_profile(topic.qos))

        self.pub_pressure = publisher(FluidPressure, DAMPER_PRESSURE)
        self.pub_filtered = publisher(FluidPressure, DAMPER_PRESSURE_FILTERED)
        self.pub_setpoint = publisher(FluidPressure, DAMPER_PRESSURE_SETPOINT)
        self.pub_valve = publisher(Float64, DAMPER_VALVE_COMMAND)
        self.pub_zeta = publisher(Float64, DAMPER_ZETA_A)
        self.pub_k = publisher(Float64, DAMPER_K)
        self.pub_gas = publisher(Float64, DAMPER_GAS_TEMPERATURE)
        # one message per topic kept serialized, patched per frame: no message conversion per sample
        self._pressure_msgs = [PatchedMessage(FluidPressure(), ["fluid_pressure"]) for _ in range(3)]
        self._zeta_msg, self._k_msg, self._valve_msg, self._gas_msg = (
            PatchedMessage(Float64(), ["data"]) for _ in range(4)
        )
        self._scaling = PressureScaling.of(self.geometry)
        self.create_service(Trigger, "~/reset_fault", self._reset_fault_service)
        self.create_timer(0.1, self._watchdog, clock=self._steady)
        self.start()

    @property
    def config(self) -> PressureControllerConfig:
        return self.parameters.config

    def setup_commands(self) -> list[Command]:
        return [SetRate(self.config.sample_rate_hz), SetValve(0.0)]

    # ---- control -----------------------------------------------------------------------------------------
    def on_frame(self, frame: DeviceFrame, stamp_s: float) -> None:
        if not isinstance(frame, PressureSample):
            return
        now_s = self._last_tick_s if self.sim_time else time.time()
        self._silence.frame(time.monotonic(), self._last_tick_s)
        # how late this frame is handled (a controller lagging its board): the loop plans with that delay
        lag_s = max(now_s - stamp_s, 0.0) if now_s is not None else 0.0
        self._worst_lag_s = max(self._worst_lag_s, lag_s)
        pressure_pa = self.transducer.to_pa(frame.counts)
        step = self.loop.on_reading(
            stamp_s, pressure_pa, actuate=self.active, applied=frame.valve_command, lag_s=lag_s
        )
        if self.active:
            self._command(step.valve_command)
        self._log_transition()
        for settled in self.loop.take_settled_steps():
            self.get_logger().info(settled.describe())
        self._publish(stamp_s, pressure_pa, step.filtered_pa)

    def _command(self, valve: float) -> None:
        if self.driver is not None:
            self.driver.command(SetValve(valve))
        self._valve_msg.publish_if_heard(self.pub_valve, None, valve)

    def _publish(self, stamp_s: float, measured_pa: float, filtered_pa: float) -> None:
        """The frame's seven state topics, each only while someone listens (the recorder, a sweep, a view):
        k and zeta_a of the damper as it acts, at the filtered pressure and the observed gas temperature."""
        values = (measured_pa, filtered_pa, self.plan.pressure_pa)
        publishers = (self.pub_pressure, self.pub_filtered, self.pub_setpoint)
        for msg, publisher, value in zip(self._pressure_msgs, publishers, values, strict=True):
            msg.publish_if_heard(publisher, stamp_s, value)
        pressure = max(filtered_pa, 1.0)
        ratio = self.loop.gas.temperature_ratio(pressure)
        k, zeta_a = warm_operating_point(self._scaling.k(pressure), self._scaling.zeta_a(pressure), ratio)
        if not self.loop.damper_attached:  # no air element acts on the mass
            zeta_a = k = 0.0
        self._zeta_msg.publish_if_heard(self.pub_zeta, None, zeta_a)
        self._k_msg.publish_if_heard(self.pub_k, None, k)
        self._gas_msg.publish_if_heard(self.pub_gas, None, ratio * self.loop.valve.temperature_k)

    def _silent_s(self) -> float:
        """Seconds without a handled pressure frame (control/frame_silence.py): steady clock on hardware;
        on sim time the plant time since then (the newest /clock tick, not extrapolated: a stalled plant
        moves no air), so neither a starved plant nor the controller's own unread backlog is silence."""
        return self._silence.silent_s(time.monotonic(), self._last_tick_s)

    def _watchdog(self) -> None:
        if not self.active:
            return
        with self.frame_lock:
            if self.loop.on_silence(self._silent_s(), self.config.pressure_timeout_s) is not None:
                self._command(0.0)
            self._log_transition()

    def _log_transition(self) -> None:
        state = self.loop.state
        if state is self._reported_state:
            return
        previous, self._reported_state = self._reported_state, state
        log = self.get_logger()
        if state is LoopState.FAULT:
            log.error(f"pressure fault: {self.loop.fault_reason}; valve closed until ~/reset_fault")
        elif state is LoopState.HOLD:
            log.error(f"no pressure frame for {self._silent_s():.2f} s: valve closed, holding")
        elif state is LoopState.OVER_PRESSURE:
            log.warn(f"pressure {self.loop.last_reading_pa:.6g} Pa above pressure_max_pa: venting")
        elif state is LoopState.DETACHED:
            log.info(DETACHED_MESSAGE)
        elif state is LoopState.CONTROL and previous is not LoopState.WAITING:
            log.info(f"pressure control resumed (was {previous.value})")
        alarm = self._loop_alarm()
        if alarm is not None:  # a safety state change does not wait for the 1 Hz diagnostics timer
            self.diagnostics.set(*alarm, state=state.value, fault_reason=self.loop.fault_reason)
            self.diagnostics.publish()

    def make_safe(self) -> None:
        if self.driver is not None:
            self.driver.command(SetValve(0.0))
        super().make_safe()

    def on_health(self, stats: DriverStats, level: str, message: str) -> tuple[str, str]:
        loop = self.loop
        relaxation = loop.gas.relaxation
        step = loop.steps.last
        self.diagnostics.set(
            level,
            message,
            state=loop.state.value,
            damper_attached=loop.damper_attached,
            mode=loop.drive.mode,
            setpoint_pa=self.plan.pressure_pa,
            target_zeta_a=self.plan.zeta_a,
            target_k=self.plan.k,
            filtered_pressure_pa=loop.filter.value if loop.filter.value is not None else math.nan,
            observer_low_pa=loop.bounds.low_pa,
            observer_high_pa=loop.bounds.high_pa,
            valve_command=loop.valve_command,
            over_pressure_events=loop.over_pressure_events,
            faults=loop.faults,
            fault_reason=loop.fault_reason,
            integral=loop.pid.integral,
            gas_temperature_k=loop.gas.temperature_k(),
            thermal_time_constant_s=relaxation.time_constant_s,
            thermal_time_constant_std_s=relaxation.time_constant_std_s,
            fill_conductance_scale=loop.conductance.scale(1.0),
            vent_conductance_scale=loop.conductance.scale(-1.0),
            loop_delay_s=loop.delay.seconds,
            frame_lag_s=self._worst_lag_s,
            planning_delay_s=loop.planning_delay_s(),
            last_step_settled_s=step.settled_s if step else math.nan,
            last_step_limit_s=step.limit_s if step else math.nan,
        )
        worst_lag_s, self._worst_lag_s = self._worst_lag_s, 0.0
        alarm = self._loop_alarm()
        if alarm is not None:
            return alarm
        if worst_lag_s > self.config.pressure_timeout_s and level == "OK":
            return "WARN", (
                f"frames handled up to {worst_lag_s:.2f} s after their stamp (host overloaded?): pressure "
                "steps slow to that delay"
            )
        if loop.state is LoopState.WAITING and level == "OK":
            return "WARN", "waiting for a plausible pressure reading"
        if not loop.damper_attached and level == "OK":
            return level, DETACHED_MESSAGE
        return level, message

    def _loop_alarm(self) -> tuple[str, str] | None:
        """ERROR and why, while the loop is in a safety state; None otherwise."""
        loop = self.loop
        if loop.state is LoopState.HOLD:
            return "ERROR", f"no pressure frame for {self._silent_s():.1f} s: valve closed, holding"
        if loop.state is LoopState.FAULT:
            action = (
                "venting (a reading is above pressure_max_pa)" if loop.valve_command < 0 else "valve closed"
            )
            return "ERROR", f"pressure fault: {loop.fault_reason}; {action}; ~/reset_fault to resume"
        if loop.state is LoopState.OVER_PRESSURE:
            return (
                "ERROR",
                f"pressure above pressure_max_pa = {self.config.limits.pressure_max_pa:.6g} Pa: venting",
            )
        return None

    def _reset_fault_service(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self.frame_lock:
            return self._reset_fault(response)

    def _reset_fault(self, response: Trigger.Response) -> Trigger.Response:
        reason = self.loop.reset_fault()
        response.success = not reason
        response.message = reason or "pressure fault cleared; control resumes on the next plausible reading"
        if response.success:
            self.get_logger().info(response.message)
        else:
            self.get_logger().warn(response.message)
        self._reported_state = self.loop.state
        return response

    # ---- parameters --------------------------------------------------------------------------------------
    def _on_change(self, config: PressureControllerConfig, names: set[str]) -> None:
        with self.frame_lock:
            self._apply(config, names)

    def _apply(self, config: PressureControllerConfig, names: set[str]) -> None:
        """A run-time parameter change: a new target re-plans the setpoint; gains and filter are retuned."""
        if "target_zeta_a" in names:
            self.plan = config.plan(self.geometry)
            self.loop.set_setpoint(self.plan.pressure_pa)
            self.get_logger().info(
                f"target_zeta_a {self.plan.zeta_a:.4g} -> setpoint {self.plan.pressure_pa:.6g} Pa abs "
                f"(k = {self.plan.k:.4g})"
            )
        if "damper_attached" in names:
            self.loop.set_damper_attached(config.damper_attached)
            self.get_logger().info(
                "damper attached: pressure control on" if config.damper_attached else DETACHED_MESSAGE
            )
        self.loop.retune(config)


def main(args: list[str] | None = None) -> int:
    return spin(PressureController, args)
