"""cam_motor: drives the cam motor board to ``excitation_hz`` (ramped at ``ramp_hz_per_s`` on the node clock,
limited by ``max_excitation_hz``; 0 stops) and publishes the encoder feedback on /cam/joint_state.
``~/stop`` (std_srvs/Trigger) stops the motor at once. A stall (control/cam_supervision.py: measured speed far
below the command) stops the motor and says ERROR until excitation_hz is set again."""

from __future__ import annotations

import math

from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from airdamper_rig.control.cam_supervision import StallLimits, StallMonitor
from airdamper_rig.control.filters import RateLimiter
from airdamper_rig.devices.driver import DriverStats
from airdamper_rig.devices.protocol import CamSample, Command, DeviceFrame, SetRate, SetSpeed, Stop
from airdamper_rig.nodes.board_node import BoardNode
from airdamper_rig.nodes.common import declare, spin, stamp_msg


class CamMotor(BoardNode):
    def __init__(self) -> None:
        super().__init__("cam_motor", hardware_id="cam_motor_board")
        self.max_excitation_hz: float = declare(
            self,
            "max_excitation_hz",
            6.0,
            "highest excitation frequency the rig allows [Hz]",
            minimum=0.0,
            maximum=20.0,
            read_only=True,
        )
        self.target_hz: float = declare(
            self,
            "excitation_hz",
            0.0,
            "commanded excitation (cam) frequency [Hz]; 0 stops",
            minimum=0.0,
            maximum=self.max_excitation_hz,
        )
        ramp = declare(
            self,
            "ramp_hz_per_s",
            0.5,
            "how fast the cam frequency may change [Hz/s]",
            minimum=0.01,
            maximum=20.0,
        )
        self.sample_rate_hz: float = declare(
            self,
            "sample_rate_hz",
            100.0,
            "encoder feedback rate [Hz]",
            minimum=1.0,
            maximum=1000.0,
            read_only=True,
        )
        control_rate_hz = declare(
            self,
            "control_rate_hz",
            20.0,
            "ramp update rate [Hz, node clock]",
            minimum=1.0,
            maximum=200.0,
            read_only=True,
        )
        stall_timeout_s = declare(
            self, "stall_timeout_s", StallLimits.timeout_s,
            "measured speed below half the command for this long [s] is a stall: motor stopped, ERROR",
            minimum=0.1, maximum=60.0, read_only=True,
        )  # fmt: skip
        self.stall = StallMonitor(StallLimits(timeout_s=stall_timeout_s))
        self.ramp = RateLimiter(ramp)
        self._last_tick_s: float | None = None
        self._sent_hz: float | None = None
        self.pub_state = self.create_publisher(JointState, "/cam/joint_state", 50)
        self.pub_commanded = self.create_publisher(Float64, "/cam/commanded_hz", 10)
        self.create_service(Trigger, "~/stop", self._stop_service)
        self.add_post_set_parameters_callback(self._apply)
        self.create_timer(1.0 / control_rate_hz, self._tick)
        self.start()

    def setup_commands(self) -> list[Command]:
        return [SetRate(self.sample_rate_hz), Stop()]

    def on_frame(self, frame: DeviceFrame, stamp_s: float) -> None:
        if not (self.active and isinstance(frame, CamSample)):
            return
        msg = JointState(name=["cam"], position=[frame.angle_rad], velocity=[frame.speed_rad_s])
        msg.header.stamp = stamp_msg(stamp_s)
        self.pub_state.publish(msg)
        if self.stall.update(stamp_s, self._sent_hz or 0.0, frame.speed_rad_s / (2.0 * math.pi)):
            self.get_logger().error(f"{self.stall.reason}; motor stopped until excitation_hz is set again")
            self.make_safe()
            self.pub_commanded.publish(Float64(data=0.0))
            self.diagnostics.set("ERROR", self._stall_message())
            self.diagnostics.publish()

    def _tick(self) -> None:
        now = self.ros_time_s()
        if now is None or not self.active or self.driver is None or self.stall.stalled:
            self._last_tick_s = now
            return
        dt = 0.0 if self._last_tick_s is None else max(0.0, now - self._last_tick_s)
        self._last_tick_s = now
        speed = self.ramp.step(self.target_hz, dt)
        if speed != self._sent_hz:
            self._send_speed(speed)
        self.pub_commanded.publish(Float64(data=speed))

    def _send_speed(self, speed_hz: float) -> None:
        command: Command = SetSpeed(speed_hz) if speed_hz > 0 else Stop()
        if self.driver is not None:
            self.driver.set_keepalive(SetSpeed(speed_hz))
            self.driver.send(command)
        self._sent_hz = speed_hz

    def make_safe(self) -> None:
        self.ramp.value = 0.0
        self._sent_hz = 0.0
        if self.driver is not None:
            self.driver.set_keepalive(SetSpeed(0.0))
        super().make_safe()

    def _stall_message(self) -> str:
        return f"{self.stall.reason}; motor stopped: set excitation_hz to retry"

    def on_health(self, stats: DriverStats, level: str, message: str) -> tuple[str, str]:
        self.diagnostics.set(level, message, stalled=self.stall.stalled, stalls=self.stall.stalls)
        if self.stall.stalled:
            return "ERROR", self._stall_message()
        return level, message

    def _stop_service(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.set_parameters([Parameter("excitation_hz", value=0.0)])
        self.make_safe()
        self.pub_commanded.publish(Float64(data=0.0))
        response.success = True
        response.message = "cam motor stopped; excitation_hz set to 0"
        return response

    def _apply(self, parameters: list[Parameter]) -> None:
        for p in parameters:
            if p.name == "excitation_hz":
                self.target_hz = p.value
                self.stall.reset()
            elif p.name == "ramp_hz_per_s":
                self.ramp.rate_per_s = p.value


def main(args: list[str] | None = None) -> int:
    return spin(CamMotor, args)
