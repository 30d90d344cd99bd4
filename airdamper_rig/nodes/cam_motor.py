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

from airdamper_rig.contract import CAM_COMMANDED_HZ, CAM_JOINT_NAME, CAM_JOINT_STATE, Level
from airdamper_rig.control.cam import CAM_MOTOR_PARAMETERS, CamMotorConfig, CamSpeed
from airdamper_rig.control.cam_supervision import StallMonitor
from airdamper_rig.devices.driver import DriverStats
from airdamper_rig.devices.protocol import CamSample, Command, DeviceFrame, SetRate, SetSpeed, Stop
from airdamper_rig.nodes.board_node import BoardNode
from airdamper_rig.nodes.executors import spin
from airdamper_rig.nodes.node_parameters import DeclaredParameters
from airdamper_rig.nodes.qos import qos_profile
from airdamper_rig.nodes.serialized import PatchedMessage


class CamMotor(BoardNode):
    def __init__(self, cli_args: list[str] | None = None) -> None:
        super().__init__("cam_motor", hardware_id="cam_motor_board", cli_args=cli_args)
        self.parameters = DeclaredParameters(
            self, CAM_MOTOR_PARAMETERS, CamMotorConfig(), on_change=self._on_change
        )
        config = self.parameters.config
        self.speed = CamSpeed(config.ramp_hz_per_s)
        self.stall = StallMonitor(config.stall)
        self.pub_state = self.create_publisher(
            JointState, CAM_JOINT_STATE.name, qos_profile(CAM_JOINT_STATE.qos)
        )
        self.pub_commanded = self.create_publisher(
            Float64, CAM_COMMANDED_HZ.name, qos_profile(CAM_COMMANDED_HZ.qos)
        )
        self._state_msg = PatchedMessage(  # kept serialized: stamp, angle and speed patched per sample
            JointState(name=[CAM_JOINT_NAME], position=[0.0], velocity=[0.0]), ["position[0]", "velocity[0]"]
        )
        self.create_service(Trigger, "~/stop", self._stop_service)
        self.create_timer(1.0 / config.control_rate_hz, self._tick)
        self.start()

    def setup_commands(self) -> list[Command]:
        return [SetRate(self.parameters.config.sample_rate_hz), Stop()]

    def on_frame(self, frame: DeviceFrame, stamp_s: float) -> None:
        if not (self.active and isinstance(frame, CamSample)):
            return
        self._state_msg.publish(self.pub_state, stamp_s, frame.angle_rad, frame.speed_rad_s)
        if self.stall.update(stamp_s, self.speed.sent_hz or 0.0, frame.speed_rad_s / (2.0 * math.pi)):
            self.get_logger().error(f"{self.stall.reason}; motor stopped until excitation_hz is set again")
            self.make_safe()
            self.pub_commanded.publish(Float64(data=0.0))
            self.diagnostics.set(Level.ERROR, self._stall_message())
            self.diagnostics.publish()

    def _tick(self) -> None:
        with self.frame_lock:
            self._step_speed()

    def _step_speed(self) -> None:
        """One control period: ramp the commanded speed on node time and send it when it changed."""
        now = self.ros_time_s()
        if now is None or not self.active or self.driver is None or self.stall.stalled:
            self.speed.idle(now)
            return
        speed, changed = self.speed.update(self.parameters.config.excitation_hz, now)
        if changed:
            self.driver.command(SetSpeed(speed) if speed > 0 else Stop(), keepalive=SetSpeed(speed))
        self.pub_commanded.publish(Float64(data=speed))

    def make_safe(self) -> None:
        self.speed.stop()
        super().make_safe()

    def _stall_message(self) -> str:
        return f"{self.stall.reason}; motor stopped: set excitation_hz to retry"

    def on_health(self, stats: DriverStats, level: Level, message: str) -> tuple[Level | str, str]:
        self.diagnostics.set(level, message, stalled=self.stall.stalled, stalls=self.stall.stalls)
        if self.stall.stalled:
            return Level.ERROR, self._stall_message()
        return level, message

    def _stop_service(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.set_parameters([Parameter("excitation_hz", value=0.0)])
        with self.frame_lock:
            self.make_safe()
            self.pub_commanded.publish(Float64(data=0.0))
        response.success = True
        response.message = "cam motor stopped; excitation_hz set to 0"
        return response

    def _on_change(self, config: CamMotorConfig, names: set[str]) -> None:
        with self.frame_lock:
            self.speed.ramp.rate_per_s = config.ramp_hz_per_s
            if "excitation_hz" in names:
                self.stall.reset()


def main(args: list[str] | None = None) -> int:
    return spin(CamMotor, args)
