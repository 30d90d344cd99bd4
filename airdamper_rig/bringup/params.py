"""ros2-param style formatting and parameter-file handling (messages only; no rclpy node needed)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, ParameterValue
from rclpy.parameter import Parameter, get_parameter_value, parameter_value_to_python

TYPE_NAMES = {
    ParameterType.PARAMETER_NOT_SET: "not set",
    ParameterType.PARAMETER_BOOL: "boolean",
    ParameterType.PARAMETER_INTEGER: "integer",
    ParameterType.PARAMETER_DOUBLE: "double",
    ParameterType.PARAMETER_STRING: "string",
    ParameterType.PARAMETER_BYTE_ARRAY: "byte array",
    ParameterType.PARAMETER_BOOL_ARRAY: "boolean array",
    ParameterType.PARAMETER_INTEGER_ARRAY: "integer array",
    ParameterType.PARAMETER_DOUBLE_ARRAY: "double array",
    ParameterType.PARAMETER_STRING_ARRAY: "string array",
}
# an integer given where the node holds a double (or array of them) is converted, as a user means it
_WIDENING = {
    (ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_DOUBLE),
    (ParameterType.PARAMETER_INTEGER_ARRAY, ParameterType.PARAMETER_DOUBLE_ARRAY),
}


def node_key(node_name: str) -> str:
    """Fully qualified node name ('pressure_controller' -> '/pressure_controller')."""
    return node_name if node_name.startswith("/") else f"/{node_name}"


def parse_value(text: str) -> ParameterValue:
    """A command-line value parsed as YAML, as ``ros2 param set`` does ('0.4' double, '[1, 2]' int array)."""
    return get_parameter_value(text)


def python_to_value(value: Any) -> ParameterValue:
    """A Python value (from a YAML file) as a ParameterValue; ValueError for a type ROS cannot hold."""
    try:
        return Parameter("value", value=value).get_parameter_value()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cannot be a ROS parameter: {value!r} ({exc})") from None


def coerce(value: ParameterValue, current_type: int) -> ParameterValue:
    """Widen an integer (array) to the node's double (array) type; anything else unchanged."""
    if (value.type, current_type) not in _WIDENING:
        return value
    if value.type == ParameterType.PARAMETER_INTEGER:
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value.integer_value))
    return ParameterValue(
        type=ParameterType.PARAMETER_DOUBLE_ARRAY,
        double_array_value=[float(v) for v in value.integer_array_value],
    )


def to_python(value: ParameterValue) -> Any:
    """Plain Python value (lists for arrays, None when not set)."""
    return parameter_value_to_python(value)


def values_equal(a: ParameterValue, b: ParameterValue) -> bool:
    if a.type != b.type:
        return False
    x, y = to_python(a), to_python(b)
    if isinstance(x, float) and isinstance(y, float):
        return x == y or (math.isnan(x) and math.isnan(y))
    return x == y


def format_get(value: ParameterValue, hide_type: bool = False) -> str:
    """``ros2 param get`` output: 'Double value is: 0.33' (or just the value with hide_type)."""
    python = to_python(value)
    if value.type == ParameterType.PARAMETER_NOT_SET:
        return "Parameter not set."
    text = yaml.safe_dump(python, default_flow_style=True).strip().removesuffix("...").strip()
    if hide_type:
        return text
    kind = TYPE_NAMES[value.type]
    if kind.endswith(" array"):
        return f"{kind.removesuffix(' array').capitalize()} values are: {text}"
    return f"{kind.capitalize()} value is: {text}"


def format_descriptor(descriptor: ParameterDescriptor) -> str:
    """``ros2 param describe`` output for one parameter."""
    lines = [f"Parameter name: {descriptor.name}", f"  Type: {TYPE_NAMES.get(descriptor.type, '?')}"]
    if descriptor.description:
        lines.append(f"  Description: {descriptor.description}")
    constraints: list[str] = []
    for r in descriptor.floating_point_range:
        constraints += [f"    Min value: {r.from_value}", f"    Max value: {r.to_value}"]
        if r.step:
            constraints.append(f"    Step: {r.step}")
    for r in descriptor.integer_range:
        constraints += [f"    Min value: {r.from_value}", f"    Max value: {r.to_value}"]
        if r.step:
            constraints.append(f"    Step: {r.step}")
    if descriptor.read_only:
        constraints.append("    Read only: true")
    if descriptor.additional_constraints:
        constraints.append(f"    Additional constraints: {descriptor.additional_constraints}")
    if constraints:
        lines += ["  Constraints:", *constraints]
    return "\n".join(lines)


def dump_document(node_name: str, values: Mapping[str, ParameterValue]) -> dict[str, Any]:
    """The ros2 param YAML document of one node: ``{/node: {ros__parameters: {...}}}``, nested on '.'."""
    params: dict[str, Any] = {}
    for name in sorted(values):
        *parents, leaf = name.split(".")
        level = params
        for part in parents:
            level = level.setdefault(part, {})
        level[leaf] = to_python(values[name])
    return {node_key(node_name): {"ros__parameters": params}}


def dump_yaml(node_name: str, values: Mapping[str, ParameterValue]) -> str:
    return yaml.safe_dump(dump_document(node_name, values), sort_keys=False, default_flow_style=False)


def _flatten(prefix: str, tree: Mapping[str, Any], out: dict[str, Any]) -> None:
    for key, value in tree.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, dict):
            _flatten(name, value, out)
        else:
            out[name] = value


def load_file_parameters(path: Path, node_name: str, use_wildcard: bool = True) -> dict[str, ParameterValue]:
    """Parameters for ``node_name`` in a ros2 param file: ``/**`` (if use_wildcard), then the node's section
    (``name`` or ``/name``; later wins). ValueError naming what is wrong with the file."""
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise ValueError(f"cannot read parameter file {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"parameter file {path} is not valid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"parameter file {path} must map node names to {{ros__parameters: ...}}")
    bare = node_key(node_name).lstrip("/")
    keys = (["/**"] if use_wildcard else []) + [bare, f"/{bare}"]
    selected = [k for k in keys if k in doc]
    if not selected:
        raise ValueError(
            f"parameter file {path} has no section for {node_key(node_name)} (has: {', '.join(doc)})"
        )
    flat: dict[str, Any] = {}
    for key in selected:
        section = doc[key]
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters", {}), dict):
            raise ValueError(f"section {key!r} of {path} must be {{ros__parameters: {{name: value}}}}")
        _flatten("", section.get("ros__parameters") or {}, flat)
    out: dict[str, ParameterValue] = {}
    for name, value in flat.items():
        try:
            out[name] = python_to_value(value)
        except ValueError as exc:
            raise ValueError(f"parameter {name!r} in {path} {exc}") from None
    return out


def parameter_msg(name: str, value: ParameterValue) -> ParameterMsg:
    return ParameterMsg(name=name, value=value)
