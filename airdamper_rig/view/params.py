"""ROS 2 parameters as Foxglove parameters: names ``/node.param`` (as the C++ foxglove_bridge names them) and
values converted both ways, with the ROS type of the current value kept (a whole number typed into the
Parameters panel for a double parameter stays a double)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import foxglove


def foxglove_name(node: str, parameter: str) -> str:
    """'/pressure_controller', 'target_zeta_a' -> '/pressure_controller.target_zeta_a'."""
    return f"/{node.lstrip('/')}.{parameter}"


def split_name(name: str) -> tuple[str, str]:
    """'/node.param.with.dots' -> ('/node', 'param.with.dots'); ValueError for anything else.

    ROS node names have no dots, so the first dot ends the node name."""
    node, dot, parameter = name.partition(".")
    if not node.startswith("/") or len(node) < 2 or not dot or not parameter:
        raise ValueError(f"parameter name must be '/node.parameter', got {name!r}")
    return node, parameter


def group_by_node(names: Iterable[str]) -> dict[str, list[str]]:
    """Full names -> {node: [parameter, ...]} in first-seen order; ValueError on a malformed name."""
    grouped: dict[str, list[str]] = {}
    for name in names:
        node, parameter = split_name(name)
        grouped.setdefault(node, []).append(parameter)
    return grouped


def to_foxglove(name: str, value: Any) -> foxglove.Parameter:
    """A Foxglove parameter from a Python value of a ROS parameter (None = not set)."""
    if value is None:
        return foxglove.Parameter(name)
    if isinstance(value, float):
        return foxglove.Parameter(name, value=value, type=foxglove.ParameterType.Float64)
    if isinstance(value, (bytes, bytearray)):
        return foxglove.Parameter(name, value=bytes(value), type=foxglove.ParameterType.ByteArray)
    if isinstance(value, (list, tuple)):
        items = list(value)
        if items and all(isinstance(v, bytes) and len(v) == 1 for v in items):  # rclpy's byte arrays
            return foxglove.Parameter(name, value=b"".join(items), type=foxglove.ParameterType.ByteArray)
        if items and all(isinstance(v, float) for v in items):
            return foxglove.Parameter(name, value=items, type=foxglove.ParameterType.Float64Array)
        return foxglove.Parameter(name, value=items)
    return foxglove.Parameter(name, value=value)


def coerce(new: Any, current: Any) -> Any:
    """``new`` (from a client) in the ROS type of ``current``: int -> float for doubles and double arrays;
    anything else unchanged (the node then refuses a real type mismatch with its own reason)."""
    if isinstance(current, float) and isinstance(new, int) and not isinstance(new, bool):
        return float(new)
    if (
        isinstance(current, (list, tuple))
        and current
        and all(isinstance(v, float) for v in current)
        and isinstance(new, list)
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in new)
    ):
        return [float(v) for v in new]
    return new


def describe(value: Any) -> str:
    """A short text of a parameter value for messages ('0.1', 'nan', "'abc'")."""
    if isinstance(value, float):
        return f"{value:g}" if math.isfinite(value) else str(value)
    return repr(value)
