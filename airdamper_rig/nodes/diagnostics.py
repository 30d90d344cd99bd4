"""/diagnostics: one DiagnosticStatus per node, published every second."""

from __future__ import annotations

import threading

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from airdamper_rig.contract import (
    DIAGNOSTICS,
    DIAGNOSTICS_PERIOD_S,
    DiagnosticValue,
    Level,
)
from airdamper_rig.nodes.qos import qos_profile


class Diagnostics:
    """Publishes one DiagnosticStatus for this node on /diagnostics every ``period_s`` (node clock).
    Thread-safe: a board node sets it from its read thread too."""

    def __init__(self, node: Node, hardware_id: str = "", period_s: float = DIAGNOSTICS_PERIOD_S) -> None:
        self._node = node
        self._hardware_id = hardware_id
        self._level = Level.OK
        self._message = "starting"
        self._values: dict[str, DiagnosticValue] = {}
        self._lock = threading.Lock()
        self._publisher = node.create_publisher(
            DiagnosticArray, DIAGNOSTICS.name, qos_profile(DIAGNOSTICS.qos)
        )
        self._timer = node.create_timer(period_s, self.publish)

    def set(self, level: Level | str, message: str, **values: DiagnosticValue) -> None:
        """Set the current level, message and key/values (kept until changed)."""
        try:
            checked = Level(level)
        except ValueError:
            raise ValueError(
                f"diagnostic level must be one of {[v.value for v in Level]}, got {level!r}"
            ) from None
        with self._lock:
            self._level, self._message = checked, message
            self._values.update(values)

    @property
    def level(self) -> Level:
        return self._level

    def publish(self) -> None:
        with self._lock:
            level, message, values = self._level, self._message, sorted(self._values.items())
        status = DiagnosticStatus(
            level=bytes([level.code]),  # a ROS byte field
            name=self._node.get_fully_qualified_name(),
            message=message,
            hardware_id=self._hardware_id,
            values=[KeyValue(key=str(k), value=_format_value(v)) for k, v in values],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(msg)


def _format_value(value: DiagnosticValue) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)
