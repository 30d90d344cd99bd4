"""lvdt_publisher: one LVDT board -> sensor_msgs/JointState, one message per device sample, stamped from
device time (run twice: ``__node:=lvdt_base`` -> /lvdt/base, ``__node:=lvdt_sprung`` -> /lvdt/sprung)."""

from __future__ import annotations

from sensor_msgs.msg import JointState

from airdamper_rig.contract import LVDT_QOS, lvdt_joint_name, lvdt_topic_name
from airdamper_rig.devices.calibration import (
    CALIBRATION_RECORD_PARAMETERS,
    LVDT_CHANNEL_PARAMETERS,
    CalibrationRecord,
    LvdtChannelConfig,
)
from airdamper_rig.devices.protocol import Command, DeviceFrame, LvdtSample, SetRate
from airdamper_rig.nodes.board_node import BoardNode
from airdamper_rig.nodes.executors import spin
from airdamper_rig.nodes.node_parameters import DeclaredParameters, declare_parameters
from airdamper_rig.nodes.qos import qos_profile
from airdamper_rig.nodes.serialized import PatchedMessage


class LvdtPublisher(BoardNode):
    def __init__(self, cli_args: list[str] | None = None) -> None:
        super().__init__("lvdt", hardware_id="lvdt", cli_args=cli_args)
        name = self.get_name()
        base = LvdtChannelConfig(joint_name=lvdt_joint_name(name), topic=lvdt_topic_name(name))
        self.parameters = DeclaredParameters(self, LVDT_CHANNEL_PARAMETERS, base, on_change=self._on_change)
        self.channel = self.parameters.config
        self.calibration_record = declare_parameters(self, CALIBRATION_RECORD_PARAMETERS, CalibrationRecord())
        self.publisher = self.create_publisher(JointState, self.channel.topic, qos_profile(LVDT_QOS))
        # kept serialized, stamp and position patched per sample: no message conversion on the 250 Hz path
        prototype = JointState(name=[self.channel.joint_name], position=[0.0])
        self._msg = PatchedMessage(prototype, ["position[0]"])
        self.start()

    def setup_commands(self) -> list[Command]:
        return [SetRate(self.channel.sample_rate_hz)]

    def on_frame(self, frame: DeviceFrame, stamp_s: float) -> None:
        if not (self.active and isinstance(frame, LvdtSample)):
            return
        self._msg.publish(self.publisher, stamp_s, self.channel.calibration.to_meters(frame.counts))

    def _on_change(self, channel: LvdtChannelConfig, names: set[str]) -> None:
        with self.frame_lock:
            self.channel = channel
            if "sample_rate_hz" in names and self.driver is not None:
                self.driver.set_setup(self.setup_commands())
                self.driver.send(SetRate(channel.sample_rate_hz))


def main(args: list[str] | None = None) -> int:
    return spin(LvdtPublisher, args)
