"""A message kept serialized and patched in place, for the read threads' per-sample publishes.

``publisher.publish(msg)`` converts the Python message to C and serializes it on every call; a board node
publishes the same message with only its stamp and a few float64 values changed. :class:`PatchedMessage`
serializes a prototype once (CDR, little endian), finds where the stamp and the named float64 fields sit by
filling them with marker values, and from then on writes new values into those bytes; ``publish`` hands the
bytes to rclpy's raw publish. What goes on the wire deserializes to the same message, field for field, as
``serialize_message`` gives for the same values (checked at construction). Bytes are not compared: rmw leaves
the CDR alignment padding uninitialised, so two serializations of one message may differ there.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any

from rclpy.publisher import Publisher
from rclpy.serialization import deserialize_message, serialize_message

from airdamper_rig.cdr import CDR_LE
from airdamper_rig.contract import stamp_parts

STAMP = struct.Struct("<iI")  # builtin_interfaces/Time: int32 sec, uint32 nanosec
FLOAT64 = struct.Struct("<d")
STAMP_MARKER = (0x5A3C_96E1, 0x3A5C_96E1)  # sec, nanosec (a valid nanosec < 1e9)
FLOAT64_MARKERS = tuple(-1.0e-301 * (3 + 2 * k) for k in range(8))  # values no message field holds


def _set_field(msg: Any, field: str, value: float) -> None:
    """``field`` is an attribute (``fluid_pressure``) or the first element of an array (``position[0]``)."""
    name, _, index = field.partition("[")
    if index:
        getattr(msg, name)[int(index.rstrip("]"))] = value
    else:
        setattr(msg, name, value)


def _offset(data: bytes, marker: bytes, what: str) -> int:
    if data.count(marker) != 1:
        raise ValueError(f"cannot locate {what} in the serialized message")
    return data.index(marker)


class PatchedMessage:
    """The serialized bytes of ``prototype`` with its ``header.stamp`` (if it has a header) and the float64
    ``fields`` (attributes, or ``name[i]`` array elements) rewritten by :meth:`fill`."""

    def __init__(self, prototype: Any, fields: Sequence[str]) -> None:
        if len(fields) > len(FLOAT64_MARKERS):
            raise ValueError(f"at most {len(FLOAT64_MARKERS)} fields, got {len(fields)}")
        self._type = type(prototype)
        self._fields = tuple(fields)
        self._stamped = stamped = hasattr(prototype, "header")
        marked = self._copy(prototype)
        if stamped:
            marked.header.stamp.sec, marked.header.stamp.nanosec = STAMP_MARKER
        for field, marker in zip(self._fields, FLOAT64_MARKERS, strict=False):
            _set_field(marked, field, marker)
        data = serialize_message(marked)
        if data[:2] != CDR_LE:
            raise ValueError(f"{self._type.__name__} does not serialize as little-endian CDR")
        self._stamp_offset = _offset(data, STAMP.pack(*STAMP_MARKER), "header.stamp") if stamped else -1
        self._offsets = [
            _offset(data, FLOAT64.pack(marker), field)
            for field, marker in zip(self._fields, FLOAT64_MARKERS, strict=False)
        ]
        self._buffer = bytearray(serialize_message(prototype))
        self._check(prototype)

    def _copy(self, msg: Any) -> Any:
        return deserialize_message(serialize_message(msg), self._type)

    def _check(self, prototype: Any) -> None:
        """The patched bytes deserialize to the message with values unlike the markers."""
        expected = self._copy(prototype)
        values = [1.0 + 0.25 * k for k in range(len(self._fields))]
        for field, value in zip(self._fields, values, strict=True):
            _set_field(expected, field, value)
        stamp_s = 1_700_000_000.123456789
        if self._stamped:
            expected.header.stamp.sec, expected.header.stamp.nanosec = stamp_parts(stamp_s)
        if deserialize_message(self.fill(stamp_s, *values), self._type) != expected:
            raise ValueError(f"patching {self._type.__name__} does not reproduce its serialization")
        self._buffer[:] = serialize_message(prototype)

    def fill(self, stamp_s: float | None, *values: float) -> bytes:
        """The message with the stamp ``stamp_s`` [s] (None: no header, or keep the last stamp) and
        ``values`` in the order of ``fields``, serialized."""
        buffer = self._buffer
        if self._stamped and stamp_s is not None:
            STAMP.pack_into(buffer, self._stamp_offset, *stamp_parts(stamp_s))
        for offset, value in zip(self._offsets, values, strict=True):
            FLOAT64.pack_into(buffer, offset, value)
        return bytes(buffer)

    def publish(self, publisher: Publisher, stamp_s: float | None, *values: float) -> None:
        """Fill and publish on ``publisher``, which must publish this message's type (raw bytes pass rclpy's
        type check unseen, so it is made here)."""
        expected: Any = publisher.msg_type
        if expected is not self._type:
            raise TypeError(f"{self._type.__name__} bytes for a {expected.__name__} publisher")
        publisher.publish(self.fill(stamp_s, *values))

    def publish_if_heard(self, publisher: Publisher, stamp_s: float | None, *values: float) -> bool:
        """``publish`` while a subscription is matched; else nothing (about 1 us instead of 20-100 us), which
        suits a volatile topic with no one listening: a late subscriber gets no history anyway."""
        if publisher.get_subscription_count() == 0:
            return False
        self.publish(publisher, stamp_s, *values)
        return True
