"""ros2msg schema text of message and service types, assembled from the installed .msg / .srv files.

The Foxglove WebSocket protocol (and MCAP) describe a ROS 2 type as its .msg text followed by the text of
every type it uses, each once, after a separator line and ``MSG: pkg/Name``. The files are read from
``<prefix>/share/<pkg>/{msg,srv}/`` of each ``AMENT_PREFIX_PATH`` prefix, then of this Python's prefix (the
venv, where the ros-* wheels install them), so the schema always matches the installed type support.
"""

from __future__ import annotations

import functools
import os
import re
import struct
import sys
from dataclasses import dataclass
from pathlib import Path

from airdamper_rig.contract import NS_PER_S

SEPARATOR = "=" * 80
PRIMITIVES = frozenset(
    {"bool", "byte", "char", "float32", "float64", "string", "wstring"}
    | {f"{sign}int{bits}" for sign in ("", "u") for bits in (8, 16, 32, 64)}
)
TIME_TYPE = "builtin_interfaces/Time"
_SERVICE_SPLIT = re.compile(r"^---\s*$", re.MULTILINE)
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_TYPE_BASE = re.compile(r"[A-Za-z0-9_/]*")
# CDR encapsulation identifiers (first two bytes): CDR and PLAIN_CDR2, big and little endian; their final
# structs start right after the 4-byte encapsulation header.
_PLAIN_ENCAPSULATIONS = {b"\x00\x00": ">", b"\x00\x01": "<", b"\x00\x06": ">", b"\x00\x07": "<"}


class SchemaError(LookupError):
    """A type (or one it uses) whose definition file is not installed here."""


def share_prefixes(environ: dict[str, str] | None = None) -> list[Path]:
    """Install prefixes searched for ``share/<pkg>``: AMENT_PREFIX_PATH in order, then sys.prefix."""
    env = os.environ if environ is None else environ
    prefixes = [Path(p) for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [*prefixes, Path(sys.prefix)]


@functools.cache
def _definition_file(package: str, kind: str, name: str) -> Path:
    for prefix in share_prefixes():
        path = prefix / "share" / package / kind / f"{name}.{kind}"
        if path.is_file():
            return path
    raise SchemaError(f"no {package}/{kind}/{name}.{kind} installed (searched {share_prefixes()})")


def _split_type(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Name' or 'pkg/Name' -> (pkg, kind, Name); kind is 'msg' unless given."""
    parts = type_name.split("/")
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    raise SchemaError(f"not a ROS 2 type name: {type_name!r} (want pkg/msg/Name)")


def field_types(text: str, package: str) -> list[str]:
    """The complex (non-primitive) field types of a .msg text, as 'pkg/Name', in field order; constants and
    comments skipped, array and bound suffixes stripped, same-package short names qualified."""
    found: list[str] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        type_token, _, rest = line.partition(" ")
        name = _NAME.match(rest.lstrip())
        if name is None or rest.lstrip()[name.end() :].lstrip().startswith("="):
            continue  # not a field, or a constant (TYPE NAME=VALUE)
        match = _TYPE_BASE.match(type_token)  # drops [N], [<=N], [] and <=N bounds
        base = match.group() if match else type_token
        found.append(base if base in PRIMITIVES or "/" in base else f"{package}/{base}")
    return found


@dataclass(frozen=True)
class MessageDefinition:
    """One type's own .msg text and the complex types it uses directly."""

    name: str  # pkg/Name
    text: str
    uses: tuple[str, ...]  # field types in order, primitives included (for the leading-stamp test)


@functools.cache
def _message(type_name: str) -> MessageDefinition:
    package, _, name = _split_type(type_name)
    text = _definition_file(package, "msg", name).read_text()
    return MessageDefinition(f"{package}/{name}", text, tuple(field_types(text, package)))


def _assemble(text: str, package: str) -> str:
    """``text`` followed by every complex type it uses (depth first, each once) in ros2msg form."""
    parts = [text.rstrip("\n")]
    seen: set[str] = set()
    pending = [t for t in field_types(text, package) if t not in PRIMITIVES]
    while pending:
        dep = pending.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        definition = _message(dep)
        parts.append(f"{SEPARATOR}\nMSG: {definition.name}\n{definition.text.rstrip(chr(10))}")
        pending = [t for t in definition.uses if t not in PRIMITIVES] + pending
    return "\n".join(parts) + "\n"


@functools.cache
def message_schema(type_name: str) -> str:
    """ros2msg text of ``pkg/msg/Name`` with its dependencies; SchemaError when a file is missing."""
    package, kind, name = _split_type(type_name)
    if kind != "msg":
        raise SchemaError(f"{type_name} is not a message type")
    return _assemble(_message(f"{package}/{name}").text, package)


@functools.cache
def service_schemas(type_name: str) -> tuple[str, str]:
    """ros2msg texts (request, response) of ``pkg/srv/Name``; SchemaError when a file is missing."""
    package, kind, name = _split_type(type_name)
    if kind != "srv":
        raise SchemaError(f"{type_name} is not a service type")
    text = _definition_file(package, "srv", name).read_text()
    halves = _SERVICE_SPLIT.split(text, maxsplit=1)
    if len(halves) != 2:
        raise SchemaError(f"{type_name}: no '---' line between request and response")
    request, response = (_assemble(half.strip("\n") + "\n", package) for half in halves)
    return request, response


@functools.cache
def starts_with_stamp(type_name: str) -> bool:
    """True when the type's first field is (or starts with, like std_msgs/Header) a builtin_interfaces/Time,
    so its CDR carries the stamp right after the encapsulation header."""
    package, _, name = _split_type(type_name)
    current = f"{package}/{name}"
    for _ in range(16):  # nesting depth guard
        if current == TIME_TYPE:
            return True
        uses = _message(current).uses
        if not uses or uses[0] in PRIMITIVES:
            return False
        current = uses[0]
    return False


def cdr_time_ns(data: bytes | memoryview) -> int | None:
    """The leading builtin_interfaces/Time of a CDR message [ns] (zero included), without decoding the
    rest; None when the message is too short or its encapsulation is not plain CDR."""
    if len(data) < 12:
        return None
    order = _PLAIN_ENCAPSULATIONS.get(bytes(data[:2]))
    if order is None:
        return None
    sec, nanosec = struct.unpack_from(order + "iI", data, 4)
    return int(sec * NS_PER_S + nanosec)


def cdr_stamp_ns(data: bytes | memoryview) -> int | None:
    """:func:`cdr_time_ns`, None also when the stamp is zero (not set)."""
    stamp = cdr_time_ns(data)
    return stamp if stamp is not None and stamp > 0 else None
