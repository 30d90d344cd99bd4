"""The boards' ASCII line protocol: typed frames, an encoder and a parser that never raises.

One frame per line: ``$BODY*HH\\r\\n``; ``BODY`` is comma-separated printable ASCII, ``HH`` the XOR of the
BODY bytes as two hex digits (NMEA style). Samples carry a 16-bit device sequence number and a 32-bit
device timestamp in microseconds (both wrap). The frame table is in README.md ("Serial line protocol").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Generic, Literal, TypeVar, overload

MAX_LINE_BYTES = 96  # longest valid line including '$', '*HH' and CRLF
SEQ_MODULUS = 1 << 16
DEVICE_TIME_MODULUS_US = 1 << 32
ERROR_KINDS = ("bad_checksum", "malformed", "overlong", "out_of_range")
LVDT_COUNTS_RANGE = (-2048, 2047)
ANGLE_URAD_MAX = 6_283_186
SPEED_MRAD_S_MAX = 200_000
PRESSURE_COUNTS_RANGE = (0, 4095)  # 12-bit unsigned ADC of the transducer's output over 0..5 V
SAMPLE_RATE_RANGE_HZ = (0.1, 5000.0)
CAM_SPEED_RANGE_HZ = (0.0, 20.0)
PRINTABLE = bytes(range(32, 127))  # what a body may hold
HEX_DIGITS = b"0123456789ABCDEFabcdef"


# ---- device -> host frames -------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class LvdtSample:
    """One LVDT ADC sample: raw counts (12-bit signed)."""

    seq: int
    device_time_us: int
    counts: int


@dataclass(frozen=True, slots=True)
class CamSample:
    """Cam encoder feedback: shaft angle [rad] in [0, 2 pi) and speed [rad/s]."""

    seq: int
    device_time_us: int
    angle_rad: float
    speed_rad_s: float


@dataclass(frozen=True, slots=True)
class PressureSample:
    """Pressure transducer sample: raw 12-bit ADC counts (0..4095; the host applies the calibration,
    devices.calibration.PressureCalibration) and the valve command the board is applying [-1, 1]."""

    seq: int
    device_time_us: int
    counts: int
    valve_command: float


@dataclass(frozen=True, slots=True)
class Identify:
    """Board identity; sent on request (``IDN``) and unsolicited at boot (a restart)."""

    board: str
    name: str
    firmware: str
    sample_rate_hz: float


@dataclass(frozen=True, slots=True)
class Ack:
    command: str


@dataclass(frozen=True, slots=True)
class Nak:
    command: str
    reason: str


@dataclass(frozen=True, slots=True)
class Fault:
    code: str
    text: str


# ---- host -> device commands -----------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class IdentifyQuery:
    pass


@dataclass(frozen=True, slots=True)
class SetRate:
    sample_rate_hz: float


@dataclass(frozen=True, slots=True)
class SetSpeed:
    """Cam speed in revolutions per second (= excitation frequency [Hz])."""

    speed_hz: float


@dataclass(frozen=True, slots=True)
class SetValve:
    """Valve command: -1 full vent .. +1 full fill."""

    command: float


@dataclass(frozen=True, slots=True)
class Stop:
    pass


@dataclass(frozen=True, slots=True)
class Ping:
    pass


Sample = LvdtSample | CamSample | PressureSample
DeviceFrame = LvdtSample | CamSample | PressureSample | Identify | Ack | Nak | Fault
Command = IdentifyQuery | SetRate | SetSpeed | SetValve | Stop | Ping
Frame = DeviceFrame | Command

COMMAND_TAGS: dict[type, str] = {
    IdentifyQuery: "IDN",
    SetRate: "RATE",
    SetSpeed: "SPEED",
    SetValve: "VALVE",
    Stop: "STOP",
    Ping: "PING",
}


def checksum(body: bytes) -> int:
    """XOR of the body bytes (between '$' and '*')."""
    value = 0
    for b in body:
        value ^= b
    return value


def frame_line(body: str) -> bytes:
    """Wrap a body as a complete line ``$body*HH\\r\\n``."""
    raw = body.encode("ascii")
    return b"$" + raw + b"*" + f"{checksum(raw):02X}".encode() + b"\r\n"


def _clean_text(text: str) -> str:
    """Free text fields: printable ASCII without the separators."""
    return "".join(c if 32 <= ord(c) < 127 and c not in ",*$" else "_" for c in text)[:40]


def encode_body(frame: Frame) -> str:
    """The body of a frame (no '$', checksum or line end)."""
    match frame:
        case LvdtSample(seq, t, counts):
            return f"LVD,{seq % SEQ_MODULUS},{t % DEVICE_TIME_MODULUS_US},{counts}"
        case CamSample(seq, t, angle, speed):
            angle_urad = round((angle % (2 * math.pi)) * 1e6)
            return f"CAM,{seq % SEQ_MODULUS},{t % DEVICE_TIME_MODULUS_US},{angle_urad},{round(speed * 1e3)}"
        case PressureSample(seq, t, counts, valve):
            return f"PRS,{seq % SEQ_MODULUS},{t % DEVICE_TIME_MODULUS_US},{counts},{round(valve * 1e3)}"
        case Identify(board, name, fw, rate):
            return f"IDN,{_clean_text(board)},{_clean_text(name)},{_clean_text(fw)},{rate:.6g}"
        case Ack(cmd):
            return f"ACK,{_clean_text(cmd)}"
        case Nak(cmd, reason):
            return f"NAK,{_clean_text(cmd)},{_clean_text(reason)}"
        case Fault(code, text):
            return f"FLT,{_clean_text(code)},{_clean_text(text)}"
        case SetRate(rate):
            return f"RATE,{rate:.6g}"
        case SetSpeed(speed):
            return f"SPEED,{speed:.6f}"
        case SetValve(cmd):
            return f"VALVE,{cmd:.4f}"
        case IdentifyQuery() | Stop() | Ping():
            return COMMAND_TAGS[type(frame)]
    raise TypeError(f"cannot encode {frame!r}")


def encode(frame: Frame) -> bytes:
    """A complete protocol line for a frame."""
    return frame_line(encode_body(frame))


# ---- parsing ---------------------------------------------------------------------------------------------
class _OutOfRangeError(ValueError):
    pass


def _int(text: str, lo: int, hi: int) -> int:
    if not text or not (text.isdigit() or (text[0] == "-" and text[1:].isdigit())):
        raise ValueError(f"not an integer: {text!r}")
    value = int(text)
    if not lo <= value <= hi:
        raise _OutOfRangeError(f"{value} outside [{lo}, {hi}]")
    return value


def _float(text: str, lo: float, hi: float) -> float:
    if not text or len(text) > 24 or any(c not in "0123456789+-.eE" for c in text):
        raise ValueError(f"not a number: {text!r}")
    value = float(text)
    if not (math.isfinite(value) and lo <= value <= hi):
        raise _OutOfRangeError(f"{value} outside [{lo}, {hi}]")
    return value


def _seq_time(f: list[str]) -> tuple[int, int]:
    return _int(f[0], 0, SEQ_MODULUS - 1), _int(f[1], 0, DEVICE_TIME_MODULUS_US - 1)


def _lvd(f: list[str]) -> LvdtSample:
    return LvdtSample(*_seq_time(f), _int(f[2], *LVDT_COUNTS_RANGE))


def _cam(f: list[str]) -> CamSample:
    angle = _int(f[2], 0, ANGLE_URAD_MAX) * 1e-6
    return CamSample(*_seq_time(f), angle, _int(f[3], -SPEED_MRAD_S_MAX, SPEED_MRAD_S_MAX) * 1e-3)


def _prs(f: list[str]) -> PressureSample:
    return PressureSample(*_seq_time(f), _int(f[2], *PRESSURE_COUNTS_RANGE), _int(f[3], -1000, 1000) * 1e-3)


def _text(text: str) -> str:
    if not text:
        raise ValueError("empty text field")
    return text


_DEVICE_PARSERS: dict[str, tuple[int, Callable[[list[str]], DeviceFrame]]] = {
    "LVD": (3, _lvd),
    "CAM": (4, _cam),
    "PRS": (4, _prs),
    "IDN": (
        4,
        lambda f: Identify(_text(f[0]), _text(f[1]), _text(f[2]), _float(f[3], *SAMPLE_RATE_RANGE_HZ)),
    ),
    "ACK": (1, lambda f: Ack(_text(f[0]))),
    "NAK": (2, lambda f: Nak(_text(f[0]), _text(f[1]))),
    "FLT": (2, lambda f: Fault(_text(f[0]), _text(f[1]))),
}

_COMMAND_PARSERS: dict[str, tuple[int, Callable[[list[str]], Command]]] = {
    "IDN": (0, lambda f: IdentifyQuery()),
    "RATE": (1, lambda f: SetRate(_float(f[0], *SAMPLE_RATE_RANGE_HZ))),
    "SPEED": (1, lambda f: SetSpeed(_float(f[0], *CAM_SPEED_RANGE_HZ))),
    "VALVE": (1, lambda f: SetValve(_float(f[0], -1.0, 1.0))),
    "STOP": (0, lambda f: Stop()),
    "PING": (0, lambda f: Ping()),
}


F = TypeVar("F", DeviceFrame, Command)


class LineParser(Generic[F]):
    """Incremental parser: ``feed(bytes)`` returns the complete, valid frames; errors are only counted.

    ``direction="device"`` parses what boards send (samples, IDN/ACK/NAK/FLT); ``"host"`` parses commands.
    Never raises on any input; after any error it resynchronises at the next line end (or the last '$' on a
    line, so garbage glued in front of a frame costs only the garbage).
    """

    @overload
    def __init__(self: LineParser[DeviceFrame], direction: Literal["device"] = "device") -> None: ...
    @overload
    def __init__(self: LineParser[Command], direction: Literal["host"]) -> None: ...
    def __init__(self, direction: str = "device") -> None:
        if direction not in ("device", "host"):
            raise ValueError(f"direction must be 'device' or 'host', got {direction!r}")
        parsers: Mapping[str, tuple[int, Callable[[list[str]], DeviceFrame | Command]]]
        parsers = _DEVICE_PARSERS if direction == "device" else _COMMAND_PARSERS
        self._parsers: Mapping[str, tuple[int, Callable[[list[str]], F]]] = parsers  # type: ignore[assignment]
        self._buffer = bytearray()
        self._discarding = False
        self._joining = False  # the next line may be the tail of one cut by a port open: see resync()
        self.frames = 0
        self.errors: dict[str, int] = dict.fromkeys(ERROR_KINDS, 0)
        self.last_error = ""

    @property
    def error_count(self) -> int:
        return sum(self.errors.values())

    def _error(self, kind: str, detail: str) -> None:
        self.errors[kind] += 1
        self.last_error = f"{kind}: {detail}"[:120]

    def resync(self) -> None:
        """The stream restarts at an unknown byte (a port just (re)opened: the open flushes its input
        anywhere). The buffered partial line is dropped, and so is the first line that follows when it has
        no '$' (the tail of a line the flush cut). Neither counts as an error."""
        self._buffer.clear()
        self._discarding = False
        self._joining = True

    def feed(self, data: bytes) -> list[F]:
        """Consume bytes; return the frames completed by them, in order."""
        out: list[F] = []
        self._buffer += data
        while True:
            end = self._buffer.find(b"\n")
            if end < 0:
                break
            line = bytes(self._buffer[:end])
            del self._buffer[: end + 1]
            if self._discarding:
                self._discarding = False
                continue
            if self._joining:
                self._joining = False
                if b"$" not in line:
                    continue
            frame = self._parse_line(line)
            if frame is not None:
                out.append(frame)
        if len(self._buffer) > MAX_LINE_BYTES:
            if not self._discarding:
                self._error("overlong", f"no line end within {MAX_LINE_BYTES} bytes")
            self._discarding = True
            self._buffer.clear()
        return out

    def _parse_line(self, line: bytes) -> F | None:
        line = line.rstrip(b"\r")
        start = line.rfind(b"$")
        if start < 0:
            if line.strip():
                self._error("malformed", "no '$' on the line")
            return None
        if line[:start].strip():
            self._error("malformed", "garbage before '$'")
        line = line[start:]
        if len(line) + 1 > MAX_LINE_BYTES:
            self._error("overlong", f"{len(line)} bytes")
            return None
        return self._parse_frame(line)

    def _parse_frame(self, line: bytes) -> F | None:
        star = line.rfind(b"*")
        if star < 0 or len(line) - star != 3:
            self._error("malformed", "missing '*HH' checksum")
            return None
        body, given = line[1:star], line[star + 1 :]
        if body.translate(None, PRINTABLE) or given.translate(None, HEX_DIGITS):  # anything else left
            self._error("malformed", "non-printable body or bad checksum digits")
            return None
        if int(given, 16) != checksum(body):
            self._error("bad_checksum", f"{given.decode()} != {checksum(body):02X}")
            return None
        fields = body.decode("ascii").split(",")
        spec = self._parsers.get(fields[0])
        if spec is None:
            self._error("malformed", f"unknown frame type {fields[0][:8]!r}")
            return None
        n_fields, build = spec
        if len(fields) - 1 != n_fields:
            self._error("malformed", f"{fields[0]} needs {n_fields} fields, got {len(fields) - 1}")
            return None
        try:
            frame = build(fields[1:])
        except _OutOfRangeError as exc:
            self._error("out_of_range", f"{fields[0]}: {exc}")
            return None
        except (ValueError, OverflowError) as exc:
            self._error("malformed", f"{fields[0]}: {exc}")
            return None
        self.frames += 1
        return frame
