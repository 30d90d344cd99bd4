"""Emulated serial boards on pseudo-terminals, speaking the real line protocol (what the sim plant exposes).

Each board owns a pty pair: the non-blocking master side is the board, the slave side (raw mode, reached
through ``port``, a stable symlink when ``link_path`` is given) is what the host driver opens with pyserial.
The plant calls ``emit`` at the board's sample instants (plant time) and ``service`` every tick; the board
quantises, stamps with its own :class:`DeviceClock`, numbers, checksums and injects faults. Writes never
block: lines a connected host does not read are queued (``backlog_lines``, bounded); with no host
listening they are dropped, as a UART does, so a host that connects late gets fresh frames.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import math
import os
import random
import struct
import termios
import time
import tty
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from airdamper_rig.devices.calibration import PressureCalibration
from airdamper_rig.devices.protocol import (
    COMMAND_TAGS,
    Ack,
    CamSample,
    Command,
    DeviceFrame,
    Identify,
    IdentifyQuery,
    LineParser,
    LvdtSample,
    Nak,
    Ping,
    PressureSample,
    Sample,
    SetRate,
    SetSpeed,
    SetValve,
    Stop,
    encode,
)

FAULTS = ("garbage", "drop", "bad_checksum", "silence", "disconnect", "restart")
FIRMWARE = "emu-1.0"
MAX_BACKLOG_LINES = 20000
COMMAND_HISTORY = 1000
"""Commands a board keeps for inspection (``BoardEmulator.commands``)."""


class DeviceClock:
    """A board's free-running microsecond counter as a function of plant time ``t_s`` [s].

    ``offset_s``: counter value [s] at plant time 0; ``drift_ppm``: rate error; ``seed``: with
    ``jitter_us`` > 0, seeds a Gaussian stamp jitter (a board latching its counter late).
    ``restart`` zeroes the counter.
    """

    def __init__(
        self, offset_s: float = 0.0, drift_ppm: float = 0.0, seed: int | None = None, jitter_us: float = 0.0
    ) -> None:
        if not (math.isfinite(offset_s) and math.isfinite(drift_ppm) and abs(drift_ppm) < 1e5):
            raise ValueError(
                f"DeviceClock needs finite offset_s and |drift_ppm| < 1e5, got {offset_s}, {drift_ppm}"
            )
        if not (math.isfinite(jitter_us) and jitter_us >= 0):
            raise ValueError(f"jitter_us must be finite and >= 0, got {jitter_us}")
        self.offset_s = offset_s
        self.drift_ppm = drift_ppm
        self.jitter_us = jitter_us
        self._rng = random.Random(seed)
        self._epoch_s = 0.0  # plant time at which the counter read offset_s

    def device_time_us(self, t_s: float) -> int:
        """The stamp [us] of a sample latched at plant time ``t_s``: the counter plus the latch jitter
        (unbounded; the protocol wraps it at 2^32)."""
        jitter = self._rng.gauss(0.0, self.jitter_us) if self.jitter_us > 0 else 0.0
        return max(0, round(self._counter_s(t_s) * 1e6 + jitter))

    def counter_us(self, t_s: float) -> int:
        """The counter [us] at plant time ``t_s``, without jitter (what /sim/board_clock tells the host)."""
        return max(0, round(self._counter_s(t_s) * 1e6))

    def _counter_s(self, t_s: float) -> float:
        return (t_s - self._epoch_s) * (1.0 + self.drift_ppm * 1e-6) + self.offset_s

    def restart(self, t_s: float) -> None:
        """Board reset: the counter restarts at 0 at plant time ``t_s``."""
        self._epoch_s = t_s
        self.offset_s = 0.0


class _Pty:
    """A pty pair: non-blocking master (the board), raw slave kept open so the link always exists."""

    def __init__(self, link_path: Path | None) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave, termios.TCSANOW)
        attrs = termios.tcgetattr(self.slave)
        attrs[3] &= ~termios.ECHO
        termios.tcsetattr(self.slave, termios.TCSANOW, attrs)
        os.set_blocking(self.master, False)
        self.slave_path = os.ttyname(self.slave)
        self.link_path = link_path
        if link_path is not None:
            link_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = link_path.with_name(f".{link_path.name}.{os.getpid()}.tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self.slave_path)
            os.replace(tmp, link_path)

    def unread_bytes(self) -> int:
        """Bytes written to the board side that no host has read yet (the slave tty's input queue)."""
        try:
            return int(struct.unpack("i", fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0"))[0])
        except OSError:
            return 0

    def close(self) -> None:
        if self.link_path is not None:
            with contextlib.suppress(OSError):
                if os.readlink(self.link_path) == self.slave_path:
                    self.link_path.unlink()
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class BoardEmulator:
    """One emulated board on a pty. Subclasses define the sample frames and the commands they accept."""

    board_kind = "generic"
    default_rate_hz = 100.0
    rate_range_hz = (1.0, 2000.0)

    def __init__(
        self,
        name: str,
        *,
        clock: DeviceClock | None = None,
        link_path: str | os.PathLike[str] | None = None,
        sample_rate_hz: float | None = None,
        watchdog_s: float = 1.0,
        seed: int | None = None,
    ) -> None:
        rate = self.default_rate_hz if sample_rate_hz is None else float(sample_rate_hz)
        if not self.rate_range_hz[0] <= rate <= self.rate_range_hz[1]:
            raise ValueError(f"{name}: sample_rate_hz must be in {list(self.rate_range_hz)}, got {rate}")
        self.name = name
        self.clock = clock if clock is not None else DeviceClock()
        self.boot_rate_hz = rate
        self.sample_rate_hz = rate
        self.watchdog_s = watchdog_s
        self.host_connected = False
        self.lines_sent = 0
        self.lines_lost = 0
        # the last COMMAND_HISTORY valid commands received, in order (for tests/inspection); bounded, since a
        # host sends about 100 a second for as long as the sim runs (a list grew sim_plant by 36 MB an hour)
        self.commands: deque[Command] = deque(maxlen=COMMAND_HISTORY)
        self._link = Path(link_path) if link_path is not None else None
        self._pty: _Pty | None = _Pty(self._link)
        self._parser = LineParser("host")
        self._backlog: deque[bytes] = deque()
        self._seq = 0
        self._last_command_s = -math.inf
        self._rng = random.Random(seed)
        self._faults: dict[str, dict[str, float]] = {}
        self._restart_pending = False
        self._closed = False
        # True: sample frames wait for flush() (the sim writes a chunk at once); replies still go at service()
        self.buffer_output = False
        self._reply_queued = False
        self._refused_lines = 0  # left in the backlog by the last write
        self._bytes_sent = 0  # of the lines_sent: their mean length converts the tty's unread bytes to lines

    # ---- public API --------------------------------------------------------------------------------------
    @property
    def port(self) -> str:
        if self._link is not None:
            return str(self._link)
        return self._pty.slave_path if self._pty is not None else ""

    @property
    def backlog_lines(self) -> int:
        """Frames a connected host has left unread: those waiting in the tty (its input queue, at the mean
        line length) and those the last write could not get out. The tty alone holds 4 KiB, about 100 frames,
        seconds of plant time at 3x real time: counting only the refused ones let a starved host lag its
        plant by seconds before the plant held."""
        refused = min(self._refused_lines, len(self._backlog))
        if self._pty is None or not self.lines_sent:
            return refused
        mean_line_bytes = max(self._bytes_sent / self.lines_sent, 1.0)
        return refused + int(self._pty.unread_bytes() / mean_line_bytes)

    @property
    def queued_lines(self) -> int:
        """Every frame not yet written: refused, or held for the sim's next write (``buffer_output``)."""
        return len(self._backlog)

    def refresh(self) -> None:
        """Nothing to do: the backlog and the host's presence are counted as they are asked for."""

    def service(self) -> None:
        """Non-blocking: answer pending host commands, apply the host-silence watchdog, flush the backlog."""
        if self._pty is None:
            return
        for command in self._parser.feed(self._read_available()):
            self._last_command_s = time.monotonic()
            if not self.host_connected:  # a host that just (re)connected gets fresh frames, not stale ones:
                self._flush()  # the frames held for the next write go; what the port refuses is dropped
                self._drop_backlog()
            self.host_connected = True
            self.commands.append(command)
            self._handle(command)
        if self.host_connected and time.monotonic() - self._last_command_s > self.watchdog_s:
            self.host_connected = False
            self._on_host_silent()
        if not self.buffer_output or self._reply_queued:
            self._flush()

    def inject_fault(self, fault: str, **options: float) -> None:
        """Start a fault: ``garbage`` (random bytes; ``probability`` per frame, ``length``), ``drop``
        (``probability``, or ``count`` next frames), ``bad_checksum`` (same options), ``silence`` (no output),
        ``disconnect`` (pty and link vanish, as an unplugged cable), ``restart`` (board reset at next emit).
        ``clear_faults`` ends them (and re-plugs after ``disconnect``)."""
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r}; choose one of {', '.join(FAULTS)}")
        if fault == "restart":
            self._restart_pending = True
            return
        if fault == "disconnect":
            self._unplug()
        self._faults[fault] = {"probability": 1.0, **options}

    def clear_faults(self) -> None:
        self._faults.clear()
        if self._pty is None and not self._closed:
            self._pty = _Pty(self._link)
            self._parser = LineParser("host")
            self.host_connected = False

    def close(self) -> None:
        self._closed = True
        self._unplug()

    # ---- for subclasses ----------------------------------------------------------------------------------
    def _emit_sample(self, t_s: float, build: Callable[[int, int], Sample]) -> None:
        """Stamp and number a sample (``build(seq, device_time_us)``) and send it."""
        if self._pty is None:
            return
        if self._restart_pending:
            self._restart(t_s)
        frame: Sample = build(self._seq, self.clock.device_time_us(t_s))
        self._seq = (self._seq + 1) % (1 << 16)
        self._send(frame, sample=True)

    def _accepts(self, command: Command) -> bool:
        return isinstance(command, IdentifyQuery | SetRate | Stop | Ping)

    def _apply(self, command: Command) -> str:
        """Apply an accepted command; return a NAK reason or ''."""
        if isinstance(command, SetRate):
            lo, hi = self.rate_range_hz
            if not lo <= command.sample_rate_hz <= hi:
                return f"rate outside {lo:g}..{hi:g} Hz"  # the firmware's words (firmware/common/main.c)
            self.sample_rate_hz = command.sample_rate_hz
        return ""

    def _on_host_silent(self) -> None:
        """Watchdog: the host went silent; boards with actuators make them safe."""

    # ---- internals ---------------------------------------------------------------------------------------
    def _identity(self) -> Identify:
        return Identify(self.board_kind, self.name, FIRMWARE, self.sample_rate_hz)

    def _handle(self, command: Command) -> None:
        tag = COMMAND_TAGS[type(command)]
        if not self._accepts(command):
            self._send(Nak(tag, f"unsupported by {self.board_kind}"))
            return
        reason = self._apply(command)
        if reason:
            self._send(Nak(tag, reason))
        elif isinstance(command, IdentifyQuery):
            self._send(self._identity())
        else:
            self._send(Ack(tag))

    def _restart(self, t_s: float) -> None:
        self._restart_pending = False
        self.clock.restart(t_s)
        self._seq = 0
        self.sample_rate_hz = self.boot_rate_hz
        self._on_host_silent()
        self._backlog.clear()
        self._send(self._identity())

    def _chance(self, fault: str) -> bool:
        spec = self._faults.get(fault)
        if spec is None:
            return False
        if "count" in spec:
            if spec["count"] <= 0:
                return False
            spec["count"] -= 1
            return True
        return bool(self._rng.random() < spec["probability"])

    def _send(self, frame: DeviceFrame, sample: bool = False) -> None:
        if self._pty is None or "silence" in self._faults:
            self.lines_lost += 1
            return
        if sample and self._chance("drop"):
            self.lines_lost += 1
            return
        line = encode(frame)
        if self._chance("bad_checksum"):
            line = line[:-4] + (b"00" if not line.endswith(b"*00\r\n") else b"FF") + b"\r\n"
        if self._chance("garbage"):
            length = int(self._faults["garbage"].get("length", 24))
            junk = bytes(self._rng.randrange(256) for _ in range(length))
            line = junk + line if self._rng.random() < 0.5 else junk + b"\n" + line
        self._backlog.append(line)
        self._bytes_sent += len(line)
        while len(self._backlog) > MAX_BACKLOG_LINES:
            self._backlog.popleft()
            self.lines_lost += 1
        self.lines_sent += 1
        self._reply_queued = self._reply_queued or not sample
        if not self.buffer_output:
            self._flush()

    def flush(self) -> None:
        """Write the queued frames to the port in one write (as much as it takes); see ``buffer_output``."""
        self._flush()

    def _flush(self) -> None:
        try:
            self._write_backlog()
        finally:
            self._refused_lines = len(self._backlog)

    def _write_backlog(self) -> None:
        while self._backlog and self._pty is not None:
            data = self._backlog[0] if len(self._backlog) == 1 else b"".join(self._backlog)
            try:
                written = os.write(self._pty.master, data)
            except BlockingIOError:
                if not self.host_connected:  # nobody listening: the frames fall on the floor, as on a UART
                    self._drop_backlog()
                return
            except OSError as exc:
                if exc.errno in (errno.EIO, errno.EAGAIN):
                    return
                raise
            while self._backlog and written >= len(self._backlog[0]):
                written -= len(self._backlog.popleft())
            if written:  # a line written in part: keep its rest first
                self._backlog[0] = self._backlog[0][written:]
            if self._backlog:
                return
        self._reply_queued = False

    def _drop_backlog(self) -> None:
        self.lines_lost += len(self._backlog)
        self._backlog.clear()

    def _read_available(self) -> bytes:
        chunks = []
        while self._pty is not None:
            try:
                data = os.read(self._pty.master, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno == errno.EIO:
                    break
                raise
            if not data:
                break
            chunks.append(data)
        return b"".join(chunks)

    def _unplug(self) -> None:
        if self._pty is not None:
            self._pty.close()
            self._pty = None
        self._backlog.clear()
        self.host_connected = False
        self._on_host_silent()


class LvdtBoard(BoardEmulator):
    """LVDT conditioner + 12-bit ADC over +/-25 mm."""

    board_kind = "lvdt"
    default_rate_hz = 250.0
    meters_per_count = 50e-3 / 4096

    def emit(self, t_s: float, position_m: float) -> None:
        """Quantise ``position_m`` [m] to counts (clamped to [-2048, 2047]) and send a stamped sample."""
        counts = round(position_m / self.meters_per_count) if math.isfinite(position_m) else 0
        counts = min(2047, max(-2048, counts))
        self._emit_sample(t_s, lambda seq, t_us: LvdtSample(seq, t_us, counts))


class CamMotorBoard(BoardEmulator):
    """Cam motor controller: takes a speed command [rev/s], reports encoder angle and speed."""

    board_kind = "cam_motor"
    default_rate_hz = 100.0
    bridge_duty: float | None = None  # an ideal speed-controlled drive: the plant follows the speed command

    def __init__(self, name: str, **kwargs: Any) -> None:
        self.commanded_speed_hz = 0.0
        super().__init__(name, **kwargs)

    def emit(self, t_s: float, angle_rad: float, speed_rad_s: float) -> None:
        """Send an encoder feedback frame: angle [rad] (wrapped to [0, 2 pi)), speed [rad/s]."""
        self._emit_sample(t_s, lambda seq, t_us: CamSample(seq, t_us, angle_rad, speed_rad_s))

    def _accepts(self, command: Command) -> bool:
        return super()._accepts(command) or isinstance(command, SetSpeed)

    def _apply(self, command: Command) -> str:
        if isinstance(command, SetSpeed):
            self.commanded_speed_hz = command.speed_hz
        elif isinstance(command, Stop):
            self.commanded_speed_hz = 0.0
        return super()._apply(command)

    def _on_host_silent(self) -> None:
        self.commanded_speed_hz = 0.0


class PressureBoard(BoardEmulator):
    """Pressure transducer (0.5-4.5 V for 0-10 bar abs) on the board's 12-bit ADC, with the fill/vent valve
    driver. It reports raw counts, as the firmware does; the host applies the calibration."""

    board_kind = "pressure"
    default_rate_hz = 100.0
    transfer = PressureCalibration()  # the transducer's datasheet transfer (its errors: model/sensors.py)

    def __init__(self, name: str, **kwargs: Any) -> None:
        self.valve_command = 0.0
        super().__init__(name, **kwargs)

    def emit(self, t_s: float, pressure_pa: float | None) -> None:
        """Send a transducer frame for the pressure the transducer sees [Pa absolute] (as its ADC counts,
        clamped to 0..4095) with the valve command being applied (None: a silent transducer, no frame)."""
        if pressure_pa is None:
            return
        counts = self.transfer.to_counts(pressure_pa)
        valve = self.valve_command
        self._emit_sample(t_s, lambda seq, t_us: PressureSample(seq, t_us, counts, valve))

    def _accepts(self, command: Command) -> bool:
        return super()._accepts(command) or isinstance(command, SetValve)

    def _apply(self, command: Command) -> str:
        if isinstance(command, SetValve):
            self.valve_command = command.command
        elif isinstance(command, Stop):
            self.valve_command = 0.0
        return super()._apply(command)

    def _on_host_silent(self) -> None:
        self.valve_command = 0.0
