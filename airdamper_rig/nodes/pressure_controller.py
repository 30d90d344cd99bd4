"""pressure_controller: target_zeta_a -> pressure setpoint (model inversion) -> the pressure loop
(control/pressure_loop.py: filter, PID and the transducer-independent safety rules) -> valve command to the
pressure board. Every safety decision lives in the loop; this node wires it to ROS and reports it."""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import FluidPressure
from std_msgs.msg import Float64, Header
from std_srvs.srv import Trigger

from airdamper_rig.control.filters import LowPassFilter
from airdamper_rig.control.pid import PidGains
from airdamper_rig.control.pressure_loop import LoopState, PressureLoop
from airdamper_rig.control.pressure_safety import SafetyLimits, ValveModel
from airdamper_rig.devices.driver import DriverStats
from airdamper_rig.devices.protocol import Command, DeviceFrame, PressureSample, SetRate, SetValve
from airdamper_rig.model.damper import damper_properties, plan_pressure_target
from airdamper_rig.nodes.board_node import BoardNode
from airdamper_rig.nodes.common import declare, declare_rig_geometry, spin, stamp_msg

# read-only valve and safety constants: parameter name -> (dataclass field, description, minimum, maximum)
VALVE_PARAMETERS = {
    "supply_pressure_pa": ("supply_pressure_pa", "fill valve supply [Pa abs]", 1.1e5, 2e6),
    "atmospheric_pressure_pa": ("atmospheric_pressure_pa", "vent side [Pa abs]", 5e4, 1.2e5),
    "fill_conductance_m3_per_s_pa": (
        "fill_conductance_m3_per_s_pa",
        "nominal ISO 6358 sonic conductance of the fill path [m^3/(s Pa)] (1e-8 = 1 dm^3/(s bar))",
        1e-12,
        1e-7,
    ),
    "vent_conductance_m3_per_s_pa": (
        "vent_conductance_m3_per_s_pa",
        "nominal ISO 6358 sonic conductance of the vent path [m^3/(s Pa)]",
        1e-12,
        1e-7,
    ),
    "critical_pressure_ratio": ("critical_pressure_ratio", "ISO 6358 critical ratio b [-]", 0.0, 0.99),
    "air_temperature_k": ("temperature_k", "supply air temperature [K]", 200.0, 400.0),
}
SAFETY_PARAMETERS = {
    "plausible_min_pa": (
        "plausible_min_pa",
        "a reading below this is a failed transducer [Pa abs]",
        0.0,
        2e6,
    ),
    "sensor_tolerance_pa": (
        "tolerance_pa",
        "largest |reading - true tank pressure| of a healthy transducer, noise and ripple included [Pa]",
        1.0,
        1e6,
    ),
    "conductance_low_scale": (
        "conductance_low_scale",
        "the real valve's conductance is at least this x nominal [-]",
        0.01,
        1.0,
    ),
    "conductance_high_scale": (
        "conductance_high_scale",
        "the real valve's conductance is at most this x nominal [-]",
        1.0,
        100.0,
    ),
    "drift_pa_per_s": ("drift_pa_per_s", "thermal and leak drift with the valve closed [Pa/s]", 0.0, 1e6),
    "frozen_s": (
        "frozen_s",
        "an unchanged reading for this long is a frozen transducer [s] (0: off)",
        0.0,
        600,
    ),
    "frozen_change_pa": (
        "frozen_change_pa",
        "... or while the valve certainly moved the pressure this much [Pa] (0: off)",
        0.0,
        1e6,
    ),
    "max_fill_valve_s": (
        "max_fill_valve_s",
        "fill budget: integral of the fill command without reaching the setpoint [s] (0: off)",
        0.0,
        1e4,
    ),
}


class PressureController(BoardNode):
    def __init__(self) -> None:
        super().__init__("pressure_controller", hardware_id="pressure_board", stale_timeout_s=0.5)
        self.geometry = declare_rig_geometry(self)
        self.pressure_min_pa: float = declare(
            self, "pressure_min_pa", 101325.0, "lowest pressure the rig may be set to [Pa abs]",
            minimum=0.0, maximum=2e6, read_only=True,
        )  # fmt: skip
        self.pressure_max_pa: float = declare(
            self, "pressure_max_pa", 600000.0,
            "safety limit [Pa abs]: never filled beyond (by reading or by the valve model), vented above",
            minimum=1e4, maximum=2e6, read_only=True,
        )  # fmt: skip
        target = declare(
            self, "target_zeta_a", 0.33,
            "commanded air damping ratio zeta_a [-]; refused (with the pressure it needs and the reachable "
            "interval) unless its pressure lies in [pressure_min_pa, pressure_max_pa]",
        )  # fmt: skip
        gains = PidGains(
            declare(self, "kp", 1.5e-5, "proportional gain [1/Pa]", minimum=0.0, maximum=1.0),
            declare(self, "ki", 5e-8, "integral gain [1/(Pa s)]", minimum=0.0, maximum=1.0),
            declare(
                self, "kd", 0.0, "derivative gain on the filtered pressure [s/Pa]", minimum=0.0, maximum=1.0
            ),
        )
        cutoff = declare(
            self, "filter_cutoff_hz", 0.3,
            "cutoff of the 2nd-order low-pass on the measured pressure [Hz] (well below the excitation)",
            minimum=0.01, maximum=10.0,
        )  # fmt: skip
        self.pressure_timeout_s: float = declare(
            self, "pressure_timeout_s", 0.5, "no pressure frame for this long [s] -> valve closed, hold",
            minimum=0.05, maximum=60.0, read_only=True,
        )  # fmt: skip
        self.sample_rate_hz: float = declare(
            self, "sample_rate_hz", 100.0, "pressure board sample rate [Hz]",
            minimum=1.0, maximum=1000.0, read_only=True,
        )  # fmt: skip
        valve = ValveModel.for_rig(self.geometry, **self._declare_table(VALVE_PARAMETERS, ValveModel))
        limits = SafetyLimits(
            pressure_max_pa=self.pressure_max_pa, **self._declare_table(SAFETY_PARAMETERS, SafetyLimits)
        )
        plan = plan_pressure_target(self.geometry, target, self.pressure_min_pa, self.pressure_max_pa)
        if not plan.reachable:
            raise ValueError(f"{self.get_name()}: {plan.reason}")
        self.plan = plan
        self.loop = PressureLoop(gains, cutoff, valve, limits, plan.pressure_pa)
        self._last_stamp_s: float | None = None
        self._last_frame_steady = time.monotonic()
        self._reported_state = self.loop.state
        self.pub_pressure = self.create_publisher(FluidPressure, "/damper/pressure", 10)
        self.pub_filtered = self.create_publisher(FluidPressure, "/damper/pressure_filtered", 10)
        self.pub_setpoint = self.create_publisher(FluidPressure, "/damper/pressure_setpoint", 10)
        self.pub_valve = self.create_publisher(Float64, "/damper/valve_command", 10)
        self.pub_zeta = self.create_publisher(Float64, "/damper/zeta_a", 10)
        self.pub_k = self.create_publisher(Float64, "/damper/k", 10)
        self.create_service(Trigger, "~/reset_fault", self._reset_fault_service)
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self.create_timer(0.1, self._watchdog, clock=self._steady)
        self.start()

    def _declare_table(self, table: dict, config_class: type) -> dict[str, float]:
        """Declare read-only float parameters whose defaults are ``config_class``'s field defaults."""
        defaults: dict[str, Any] = {f.name: f.default for f in dataclasses.fields(config_class)}
        return {
            field: declare(self, name, float(defaults[field]), text, minimum=lo, maximum=hi, read_only=True)
            for name, (field, text, lo, hi) in table.items()
        }

    def setup_commands(self) -> list[Command]:
        return [SetRate(self.sample_rate_hz), SetValve(0.0)]

    # ---- control -----------------------------------------------------------------------------------------
    def on_frame(self, frame: DeviceFrame, stamp_s: float) -> None:
        if not isinstance(frame, PressureSample):
            return
        self._last_frame_steady = time.monotonic()
        self._last_stamp_s = stamp_s
        step = self.loop.on_reading(stamp_s, frame.pressure_pa, actuate=self.active)
        if self.active:
            self._command(step.valve_command)
        self._log_transition()
        self._publish(stamp_msg(stamp_s), frame.pressure_pa, step.filtered_pa)

    def _command(self, valve: float) -> None:
        if self.driver is not None:
            self.driver.set_keepalive(SetValve(valve))
            self.driver.send(SetValve(valve))
        self.pub_valve.publish(Float64(data=valve))

    def _publish(self, stamp, measured_pa: float, filtered_pa: float) -> None:
        self.pub_pressure.publish(FluidPressure(header=Header(stamp=stamp), fluid_pressure=measured_pa))
        self.pub_filtered.publish(FluidPressure(header=Header(stamp=stamp), fluid_pressure=filtered_pa))
        self.pub_setpoint.publish(
            FluidPressure(header=Header(stamp=stamp), fluid_pressure=self.plan.pressure_pa)
        )
        props = damper_properties(self.geometry, max(filtered_pa, 1.0))
        self.pub_zeta.publish(Float64(data=float(props.zeta_a)))
        self.pub_k.publish(Float64(data=float(props.k)))

    def _silent_s(self) -> float:
        """Seconds without a pressure frame: steady clock, or plant time when that runs faster (sim)."""
        silent = time.monotonic() - self._last_frame_steady
        now = self.ros_time_s()
        if now is not None and self._last_stamp_s is not None:
            silent = max(silent, now - self._last_stamp_s)
        return silent

    def _watchdog(self) -> None:
        if not self.active:
            return
        if self.loop.on_silence(self._silent_s(), self.pressure_timeout_s) is not None:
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
        elif state is LoopState.CONTROL and previous is not LoopState.WAITING:
            log.info(f"pressure control resumed (was {previous.value})")
        alarm = self._loop_alarm()
        if alarm is not None:  # a safety state change does not wait for the 1 Hz diagnostics timer
            self.diagnostics.set(*alarm, state=state.value, fault_reason=self.loop.fault_reason)
            self.diagnostics.publish()

    def make_safe(self) -> None:
        if self.driver is not None:
            self.driver.set_keepalive(SetValve(0.0))
            self.driver.send(SetValve(0.0))
        super().make_safe()

    def on_health(self, stats: DriverStats, level: str, message: str) -> tuple[str, str]:
        loop = self.loop
        self.diagnostics.set(
            level,
            message,
            state=loop.state.value,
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
        )
        alarm = self._loop_alarm()
        if alarm is not None:
            return alarm
        if loop.state is LoopState.WAITING and level == "OK":
            return "WARN", "waiting for a plausible pressure reading"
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
            return "ERROR", f"pressure above pressure_max_pa = {self.pressure_max_pa:.6g} Pa: venting"
        return None

    def _reset_fault_service(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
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
    def _validate(self, parameters: list[Parameter]) -> SetParametersResult:
        gains = self.loop.pid.gains
        for p in parameters:
            if p.name == "target_zeta_a":
                plan = plan_pressure_target(
                    self.geometry, p.value, self.pressure_min_pa, self.pressure_max_pa
                )
                if not plan.reachable:
                    return SetParametersResult(successful=False, reason=plan.reason)
            elif p.name in ("kp", "ki", "kd"):
                try:
                    gains = dataclasses.replace(gains, **{p.name: p.value})
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
            elif p.name == "filter_cutoff_hz":
                try:
                    LowPassFilter(p.value)
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply(self, parameters: list[Parameter]) -> None:
        gains = self.loop.pid.gains
        for p in parameters:
            if p.name == "target_zeta_a":
                self.plan = plan_pressure_target(
                    self.geometry, p.value, self.pressure_min_pa, self.pressure_max_pa
                )
                self.loop.set_setpoint(self.plan.pressure_pa)
                self.get_logger().info(
                    f"target_zeta_a {self.plan.zeta_a:.4g} -> setpoint {self.plan.pressure_pa:.6g} Pa abs "
                    f"(k = {self.plan.k:.4g})"
                )
            elif p.name in ("kp", "ki", "kd"):
                gains = dataclasses.replace(gains, **{p.name: p.value})
            elif p.name == "filter_cutoff_hz":
                self.loop.filter.cutoff_hz = p.value
        if gains != self.loop.pid.gains:
            self.loop.pid.set_gains(gains)


def main(args: list[str] | None = None) -> int:
    return spin(PressureController, args)
