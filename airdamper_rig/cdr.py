"""Bulk CDR decoding (and encoding) of the rig's one-sample messages, in numpy.

Messages of one stream share their layout (same frame_id, joint names and array lengths), so a batch of
equal-length messages is one (n, L) byte matrix: the layout is parsed once, every row is checked to share
the structural bytes of the first, and stamps and values are read as columns. Rows that do not match are
parsed one by one (any valid JointState decodes). Little-endian CDR (what every ROS 2 RMW writes) only.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from airdamper_rig.contract import NS_PER_S

CDR_LE = b"\x00\x01"
ENCAPSULATION = b"\x00\x01\x00\x00"


class CdrError(ValueError):
    """A message that is not the expected type's little-endian CDR."""


def _align(pos: int, n: int) -> int:
    """Align ``pos`` (an offset in the buffer) to ``n`` relative to the data after the 4-byte header."""
    rel = pos - 4
    return 4 + (rel + n - 1) // n * n


@dataclass(frozen=True)
class JointStateLayout:
    """Offsets [bytes] of the fields of one JointState serialization; -1 when the array is empty."""

    size: int
    position: int
    velocity: int
    effort: int
    n_position: int
    n_velocity: int
    n_effort: int

    def value_ranges(self) -> list[tuple[int, int]]:
        """Byte ranges that vary from sample to sample (stamp and the float64 arrays)."""
        out = [(4, 12)]
        for off, n in ((self.position, self.n_position), (self.velocity, self.n_velocity)):
            if n:
                out.append((off, off + 8 * n))
        if self.n_effort:
            out.append((self.effort, self.effort + 8 * self.n_effort))
        return out


def _u32(buf: bytes, pos: int) -> int:
    if pos + 4 > len(buf):
        raise CdrError(f"truncated message: needs {pos + 4} bytes, has {len(buf)}")
    return int(struct.unpack_from("<I", buf, pos)[0])


def _skip_string(buf: bytes, pos: int) -> int:
    pos = _align(pos, 4)
    return pos + 4 + _u32(buf, pos)


def _double_array(buf: bytes, pos: int) -> tuple[int, int, int]:
    """(offset of the first element or -1, count, position after the array)."""
    pos = _align(pos, 4)
    n = _u32(buf, pos)
    pos += 4
    if n == 0:
        return -1, 0, pos
    pos = _align(pos, 8)
    end = pos + 8 * n
    if end > len(buf):
        raise CdrError(f"truncated message: float64[{n}] needs {end} bytes, has {len(buf)}")
    return pos, n, end


def joint_state_layout(buf: bytes) -> JointStateLayout:
    """Parse where the fields of one serialized sensor_msgs/JointState are."""
    if len(buf) < 16 or buf[:2] != CDR_LE:
        raise CdrError("not a little-endian CDR message (encapsulation header 00 01 expected)")
    pos = _skip_string(buf, 12)  # header.stamp (8 bytes at 4), header.frame_id
    pos = _align(pos, 4)
    n_names = _u32(buf, pos)
    pos += 4
    if n_names > len(buf):
        raise CdrError(f"implausible name count {n_names}")
    for _ in range(n_names):
        pos = _skip_string(buf, pos)
    p_off, n_p, pos = _double_array(buf, pos)
    v_off, n_v, pos = _double_array(buf, pos)
    e_off, n_e, pos = _double_array(buf, pos)
    if pos > len(buf):
        raise CdrError(f"truncated message: needs {pos} bytes, has {len(buf)}")
    return JointStateLayout(len(buf), p_off, v_off, e_off, n_p, n_v, n_e)


@dataclass(frozen=True)
class JointStateColumns:
    """First element of position/velocity per message (NaN when empty) and the header stamp [s]."""

    stamp_s: np.ndarray
    position: np.ndarray
    velocity: np.ndarray


def _stamp_s(sec: np.ndarray, nsec: np.ndarray) -> np.ndarray:
    return sec.astype(np.float64) + nsec.astype(np.float64) * 1e-9


def _column(rows: np.ndarray, offset: int) -> np.ndarray:
    return np.ascontiguousarray(rows[:, offset : offset + 8]).view("<f8").ravel()


def _decode_group(rows: np.ndarray, layout: JointStateLayout) -> tuple[np.ndarray, ...]:
    sec = np.ascontiguousarray(rows[:, 4:8]).view("<i4").ravel()
    nsec = np.ascontiguousarray(rows[:, 8:12]).view("<u4").ravel()
    nan = np.full(rows.shape[0], np.nan)
    pos = _column(rows, layout.position) if layout.n_position else nan
    vel = _column(rows, layout.velocity) if layout.n_velocity else nan
    return _stamp_s(sec, nsec), pos, vel


def _decode_one(buf: bytes) -> tuple[float, float, float]:
    layout = joint_state_layout(buf)
    sec, nsec = struct.unpack_from("<iI", buf, 4)
    pos = struct.unpack_from("<d", buf, layout.position)[0] if layout.n_position else np.nan
    vel = struct.unpack_from("<d", buf, layout.velocity)[0] if layout.n_velocity else np.nan
    return sec + nsec * 1e-9, pos, vel


def decode_joint_state_rows(rows: np.ndarray) -> JointStateColumns:
    """Decode an (n, L) uint8 matrix of equal-length serialized JointState messages."""
    n, size = rows.shape
    stamp, pos, vel = np.empty(n), np.empty(n), np.empty(n)
    if n == 0:
        return JointStateColumns(stamp, pos, vel)
    try:
        layout = joint_state_layout(rows[0].tobytes())
    except CdrError:
        layout = None
    ok = np.zeros(n, dtype=bool)
    if layout is not None:
        mask = np.ones(size, dtype=bool)
        for lo, hi in layout.value_ranges():
            mask[lo:hi] = False
        structure = rows[:, mask]
        ok = np.all(structure == structure[0], axis=1)
        s, p, v = _decode_group(rows if ok.all() else rows[ok], layout)
        stamp[ok], pos[ok], vel[ok] = s, p, v
    for i in np.flatnonzero(~ok):  # another layout of the same length: parse it alone
        stamp[i], pos[i], vel[i] = _decode_one(rows[i].tobytes())
    return JointStateColumns(stamp, pos, vel)


def decode_joint_states(messages: Sequence[bytes]) -> JointStateColumns:
    """Decode many serialized JointState messages at once (order kept)."""
    n = len(messages)
    stamp, pos, vel = np.empty(n), np.empty(n), np.empty(n)
    if n == 0:
        return JointStateColumns(stamp, pos, vel)
    lengths = np.array(list(map(len, messages)), dtype=np.int64)
    sizes = np.unique(lengths)
    for size in sizes:
        idx = np.flatnonzero(lengths == size) if sizes.size > 1 else np.arange(n)
        group = messages if sizes.size == 1 else [messages[i] for i in idx.tolist()]
        rows = np.frombuffer(b"".join(group), dtype=np.uint8).reshape(idx.size, int(size))
        cols = decode_joint_state_rows(rows)
        stamp[idx], pos[idx], vel[idx] = cols.stamp_s, cols.position, cols.velocity
    return JointStateColumns(stamp, pos, vel)


def decode_stamped_float64(messages: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """(stamp [s], value) of messages whose first field after a std_msgs/Header is a float64
    (sensor_msgs/FluidPressure: fluid_pressure [Pa])."""
    n = len(messages)
    stamp, value = np.empty(n), np.empty(n)
    for i, buf in enumerate(messages):
        if len(buf) < 16 or buf[:2] != CDR_LE:
            raise CdrError("not a little-endian CDR message (encapsulation header 00 01 expected)")
        sec, nsec = struct.unpack_from("<iI", buf, 4)
        pos = _align(_skip_string(buf, 12), 8)
        if pos + 8 > len(buf):
            raise CdrError(f"truncated message: needs {pos + 8} bytes, has {len(buf)}")
        stamp[i] = sec + nsec * 1e-9
        value[i] = struct.unpack_from("<d", buf, pos)[0]
    return stamp, value


def decode_float64(messages: Sequence[bytes]) -> np.ndarray:
    """std_msgs/Float64 data of each message."""
    out = np.empty(len(messages))
    for i, buf in enumerate(messages):
        if len(buf) < 12 or buf[:2] != CDR_LE:
            raise CdrError("not a little-endian CDR std_msgs/Float64 (12 bytes, header 00 01 expected)")
        out[i] = struct.unpack_from("<d", buf, 4)[0]
    return out


def _string(text: str) -> bytes:
    raw = text.encode() + b"\x00"
    return struct.pack("<I", len(raw)) + raw


def encode_joint_states(
    stamp_s: np.ndarray, joint_name: str, position: np.ndarray, velocity: np.ndarray | None = None,
    frame_id: str = "",
) -> list[bytes]:  # fmt: skip
    """Serialize one-joint JointState messages (little-endian CDR), vectorised over samples."""
    stamp_s = np.asarray(stamp_s, dtype=float)
    position = np.asarray(position, dtype=float)
    n = stamp_s.size
    buf = bytearray(ENCAPSULATION + b"\x00" * 8 + _string(frame_id))
    buf += b"\x00" * (_align(len(buf), 4) - len(buf)) + struct.pack("<I", 1)
    buf += b"\x00" * (_align(len(buf), 4) - len(buf)) + _string(joint_name)
    offsets = []
    for present in (True, velocity is not None):
        buf += b"\x00" * (_align(len(buf), 4) - len(buf)) + struct.pack("<I", 1 if present else 0)
        if present:
            buf += b"\x00" * (_align(len(buf), 8) - len(buf))
            offsets.append(len(buf))
            buf += b"\x00" * 8
    buf += b"\x00" * (_align(len(buf), 4) - len(buf)) + struct.pack("<I", 0)  # effort: empty
    rows = np.tile(np.frombuffer(bytes(buf), dtype=np.uint8), (n, 1))
    ns = np.round(stamp_s * 1e9).astype(np.int64)
    rows[:, 4:8] = (ns // NS_PER_S).astype("<i4").view(np.uint8).reshape(n, 4)
    rows[:, 8:12] = (ns % NS_PER_S).astype("<u4").view(np.uint8).reshape(n, 4)
    rows[:, offsets[0] : offsets[0] + 8] = position.astype("<f8").view(np.uint8).reshape(n, 8)
    if velocity is not None:
        v = np.asarray(velocity, dtype=float)
        rows[:, offsets[1] : offsets[1] + 8] = v.astype("<f8").view(np.uint8).reshape(n, 8)
    return [r.tobytes() for r in rows]
