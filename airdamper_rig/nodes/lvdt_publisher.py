"""lvdt_publisher: one LVDT board -> sensor_msgs/JointState, one message per device sample, stamped from
device time (run twice: ``__node:=lvdt_base`` -> /lvdt/base, ``__node:=lvdt_sprung`` -> /lvdt/sprung)."""

from __future__ import annotations

import math

from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from airdamper_rig.devices.calibration import LvdtCalibration
from airdamper_rig.devices.protocol import Command, DeviceFrame, LvdtSample, SetRate
from airdamper_rig.nodes.board_node import BoardNode
from airdamper_rig.nodes.common import declare, spin, stamp_msg

# DESIGN.md's JointState names for the two rig LVDTs; any other node name uses its suffix
DEFAULT_JOINT_NAMES = {"lvdt_base": "base", "lvdt_sprung": "sprung_mass"}
MAX_SAMPLE_RATE_HZ = 2000.0


def default_topic(node_name: str) -> str:
    """lvdt_base -> /lvdt/base, lvdt_sprung -> /lvdt/sprung, anything else -> /lvdt/<name>."""
    return "/lvdt/" + node_name.removeprefix("lvdt_")


class LvdtPublisher(BoardNode):
    def __init__(self) -> None:
        super().__init__("lvdt", hardware_id="lvdt")
        default_joint = DEFAULT_JOINT_NAMES.get(self.get_name(), self.get_name().removeprefix("lvdt_"))
        self.joint_name: str = declare(
            self, "joint_name", default_joint, "JointState name of this displacement", read_only=True
        )
        self.topic: str = declare(
            self, "topic", default_topic(self.get_name()), "output topic (JointState)", read_only=True
        )
        mpc = declare(
            self,
            "meters_per_count",
            50e-3 / 4096,
            "ADC LSB [m/count] (12 bit over +/-25 mm)",
            minimum=1e-9,
            maximum=1e-3,
            read_only=True,
        )
        offset = declare(
            self, "offset_m", 0.0, "added to the calibrated displacement [m]", minimum=-0.1, maximum=0.1
        )
        self.sample_rate_hz: float = declare(
            self,
            "sample_rate_hz",
            250.0,
            "board sample rate [Hz], sent to the board",
            minimum=1.0,
            maximum=MAX_SAMPLE_RATE_HZ,
        )
        self.calibration = LvdtCalibration(mpc, offset)
        depth = math.ceil(2.0 * MAX_SAMPLE_RATE_HZ)  # >= 1 s of samples at any rate it may be set to
        qos = QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
        self.publisher = self.create_publisher(JointState, self.topic, qos)
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self.start()

    def setup_commands(self) -> list[Command]:
        return [SetRate(self.sample_rate_hz)]

    def on_frame(self, frame: DeviceFrame, stamp_s: float) -> None:
        if not (self.active and isinstance(frame, LvdtSample)):
            return
        msg = JointState()
        msg.header.stamp = stamp_msg(stamp_s)
        msg.name = [self.joint_name]
        msg.position = [self.calibration.to_meters(frame.counts)]
        self.publisher.publish(msg)

    def _validate(self, parameters: list[Parameter]) -> SetParametersResult:
        for p in parameters:
            if p.name == "offset_m" and not math.isfinite(p.value):
                return SetParametersResult(successful=False, reason=f"offset_m must be finite, got {p.value}")
        return SetParametersResult(successful=True)

    def _apply(self, parameters: list[Parameter]) -> None:
        for p in parameters:
            if p.name == "offset_m":
                self.calibration = LvdtCalibration(self.calibration.meters_per_count, p.value)
            elif p.name == "sample_rate_hz":
                self.sample_rate_hz = p.value
                if self.driver is not None:
                    self.driver.set_setup(self.setup_commands())
                    self.driver.send(SetRate(p.value))


def main(args: list[str] | None = None) -> int:
    return spin(LvdtPublisher, args)
