"""pressure_controller: target_zeta_a -> pressure setpoint (model inversion) -> PID on the low-pass-filtered
pressure -> valve command to the pressure board. Safety: above pressure_max_pa the valve vents; no pressure
frame for pressure_timeout_s (steady clock) closes the valve and holds, with ERROR on /diagnostics."""

from __future__ import annotations

import dataclasses
import time

from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import FluidPressure
from std_msgs.msg import Float64, Header

from airdamper_rig.control.filters import LowPassFilter
from airdamper_rig.control.pid import Pid, PidGains
from airdamper_rig.devices.driver import DriverStats
from airdamper_rig.devices.protocol import Command, DeviceFrame, PressureSample, SetRate, SetValve
from airdamper_rig.model.damper import damper_properties, plan_pressure_target
from airdamper_rig.nodes.board_node import BoardNode
from airdamper_rig.nodes.common import declare, declare_rig_geometry, spin, stamp_msg

MAX_GAP_S = 1.0  # a gap in the pressure stamps longer than this restarts the filter and the PID history


class PressureController(BoardNode):
    def __init__(self) -> None:
        super().__init__("pressure_controller", hardware_id="pressure_board", stale_timeout_s=0.5)
        self.geometry = declare_rig_geometry(self)
        self.pressure_min_pa: float = declare(
            self,
            "pressure_min_pa",
            101325.0,
            "lowest pressure the rig may be set to [Pa abs]",
            minimum=0.0,
            maximum=2e6,
            read_only=True,
        )
        self.pressure_max_pa: float = declare(
            self,
            "pressure_max_pa",
            600000.0,
            "safety limit [Pa abs]: above it the valve vents",
            minimum=1e4,
            maximum=2e6,
            read_only=True,
        )
        target = declare(
            self,
            "target_zeta_a",
            0.33,
            "commanded air damping ratio zeta_a [-]; refused (with the pressure it needs and the reachable "
            "interval) unless its pressure lies in [pressure_min_pa, pressure_max_pa]",
        )
        gains = PidGains(
            declare(self, "kp", 1.5e-5, "proportional gain [1/Pa]", minimum=0.0, maximum=1.0),
            declare(self, "ki", 5e-8, "integral gain [1/(Pa s)]", minimum=0.0, maximum=1.0),
            declare(
                self, "kd", 0.0, "derivative gain on the filtered pressure [s/Pa]", minimum=0.0, maximum=1.0
            ),
        )
        cutoff = declare(
            self,
            "filter_cutoff_hz",
            0.3,
            "cutoff of the 2nd-order low-pass on the measured pressure [Hz] (well below the excitation)",
            minimum=0.01,
            maximum=10.0,
        )
        self.pressure_timeout_s: float = declare(
            self,
            "pressure_timeout_s",
            0.5,
            "no pressure frame for this long [s, steady] -> valve closed, hold",
            minimum=0.05,
            maximum=60.0,
            read_only=True,
        )
        self.sample_rate_hz: float = declare(
            self,
            "sample_rate_hz",
            100.0,
            "pressure board sample rate [Hz]",
            minimum=1.0,
            maximum=1000.0,
            read_only=True,
        )
        plan = plan_pressure_target(self.geometry, target, self.pressure_min_pa, self.pressure_max_pa)
        if not plan.reachable:
            raise ValueError(f"{self.get_name()}: {plan.reason}")
        self.plan = plan
        self.pid = Pid(gains)
        self.filter = LowPassFilter(cutoff)
        self.state = "waiting"  # waiting | control | over_pressure | hold
        self.valve = 0.0
        self.over_pressure_events = 0
        self._last_stamp: float | None = None
        self._last_frame_steady = time.monotonic()
        self.pub_pressure = self.create_publisher(FluidPressure, "/damper/pressure", 10)
        self.pub_filtered = self.create_publisher(FluidPressure, "/damper/pressure_filtered", 10)
        self.pub_setpoint = self.create_publisher(FluidPressure, "/damper/pressure_setpoint", 10)
        self.pub_valve = self.create_publisher(Float64, "/damper/valve_command", 10)
        self.pub_zeta = self.create_publisher(Float64, "/damper/zeta_a", 10)
        self.pub_k = self.create_publisher(Float64, "/damper/k", 10)
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self.create_timer(0.1, self._watchdog, clock=self._steady)
        self.start()

    def setup_commands(self) -> list[Command]:
        return [SetRate(self.sample_rate_hz), SetValve(0.0)]

    # ---- control -----------------------------------------------------------------------------------------
    def on_frame(self, frame: DeviceFrame, stamp_s: float) -> None:
        if not isinstance(frame, PressureSample):
            return
        self._last_frame_steady = time.monotonic()
        dt = 0.0 if self._last_stamp is None else stamp_s - self._last_stamp
        if self._last_stamp is not None and not 0.0 <= dt <= MAX_GAP_S:
            self.filter.reset()
            self.pid.reset(self.pid.integral)
            dt = 0.0
        self._last_stamp = stamp_s
        filtered = self.filter.update(frame.pressure_pa, dt)
        stamp = stamp_msg(stamp_s)
        if self.active:
            self._control(frame.pressure_pa, filtered, dt)
        self._publish(stamp, frame.pressure_pa, filtered)

    def _control(self, measured_pa: float, filtered_pa: float, dt: float) -> None:
        if measured_pa > self.pressure_max_pa:
            if self.state != "over_pressure":
                self.over_pressure_events += 1
                self.get_logger().warn(f"pressure {measured_pa:.6g} Pa above pressure_max_pa: venting")
            self.state = "over_pressure"
            self.pid.reset()
            self._command(-1.0)
            return
        if self.state != "control":
            if self.state != "waiting":
                self.get_logger().info(f"pressure control resumed (was {self.state})")
            self.pid.reset(self.pid.integral)
            self.state = "control"
        self._command(self.pid.update(self.plan.pressure_pa, filtered_pa, dt))

    def _command(self, valve: float) -> None:
        self.valve = valve
        if self.driver is not None:
            self.driver.set_keepalive(SetValve(valve))
            self.driver.send(SetValve(valve))
        self.pub_valve.publish(Float64(data=valve))

    def _publish(self, stamp, measured_pa: float, filtered_pa: float) -> None:
        self.pub_pressure.publish(FluidPressure(header=_header(stamp), fluid_pressure=measured_pa))
        self.pub_filtered.publish(FluidPressure(header=_header(stamp), fluid_pressure=filtered_pa))
        self.pub_setpoint.publish(FluidPressure(header=_header(stamp), fluid_pressure=self.plan.pressure_pa))
        props = damper_properties(self.geometry, max(filtered_pa, 1.0))
        self.pub_zeta.publish(Float64(data=float(props.zeta_a)))
        self.pub_k.publish(Float64(data=float(props.k)))

    def _watchdog(self) -> None:
        silent_s = time.monotonic() - self._last_frame_steady
        if self.active and silent_s > self.pressure_timeout_s and self.state != "hold":
            self.state = "hold"
            self._command(0.0)
            self.get_logger().error(f"no pressure frame for {silent_s:.2f} s: valve closed, holding")

    def make_safe(self) -> None:
        if self.driver is not None:
            self.driver.set_keepalive(SetValve(0.0))
            self.driver.send(SetValve(0.0))
        super().make_safe()

    def on_health(self, stats: DriverStats, level: str, message: str) -> tuple[str, str]:
        self.diagnostics.set(
            level,
            message,
            state=self.state,
            setpoint_pa=self.plan.pressure_pa,
            target_zeta_a=self.plan.zeta_a,
            target_k=self.plan.k,
            filtered_pressure_pa=self.filter.value if self.filter.value is not None else float("nan"),
            valve_command=self.valve,
            over_pressure_events=self.over_pressure_events,
            integral=self.pid.integral,
        )
        if self.state == "hold":
            silent_s = time.monotonic() - self._last_frame_steady
            return "ERROR", f"no pressure frame for {silent_s:.1f} s: valve closed, holding"
        if self.state == "over_pressure":
            return "ERROR", f"pressure above pressure_max_pa = {self.pressure_max_pa:.6g} Pa: venting"
        return level, message

    # ---- parameters --------------------------------------------------------------------------------------
    def _validate(self, parameters: list[Parameter]) -> SetParametersResult:
        gains = self.pid.gains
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
        gains = self.pid.gains
        for p in parameters:
            if p.name == "target_zeta_a":
                self.plan = plan_pressure_target(
                    self.geometry, p.value, self.pressure_min_pa, self.pressure_max_pa
                )
                self.get_logger().info(
                    f"target_zeta_a {self.plan.zeta_a:.4g} -> setpoint {self.plan.pressure_pa:.6g} Pa abs "
                    f"(k = {self.plan.k:.4g})"
                )
            elif p.name in ("kp", "ki", "kd"):
                gains = dataclasses.replace(gains, **{p.name: p.value})
            elif p.name == "filter_cutoff_hz":
                self.filter.cutoff_hz = p.value
        if gains != self.pid.gains:
            self.pid.set_gains(gains)


def _header(stamp) -> Header:
    return Header(stamp=stamp)


def main(args: list[str] | None = None) -> int:
    return spin(PressureController, args)
