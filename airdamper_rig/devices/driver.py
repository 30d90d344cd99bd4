"""pyserial driver for one board: read thread, reconnect with backoff, drop detection, device-time mapping.

``port`` is anything ``serial.serial_for_url`` accepts (a device path, a pty symlink, ``socket://...``).
Every valid frame reaches ``on_frame(frame, stamp_s)`` from the read thread; for samples ``stamp_s`` is the
sample instant mapped from device time to host time (:class:`ClockMapper`), for other frames the receipt
time. Garbage never reaches ``on_frame``: it is only counted. While ``host_time_s()`` returns None (a sim
clock not yet received) frames cannot be stamped and are discarded (counted as ``unclocked``). The driver
re-sends its keepalive command (the last actuator command, else ``PING``) every ``keepalive_s`` so the
board's watchdog stays quiet. Every ``IDN`` from the board (its boot announcement, or the answer at connect)
re-sends the setup commands and the keepalive: a board that reset lost its rate and setpoint.

With ``read_batch_s`` > 0 frames are handled in batches (on ports read from their fd: posix ttys): after each
read the thread sleeps that long on average (0.5-1.5x at random), takes what came meanwhile, then waits for
the next burst and handles both as one read, stamped at that burst's receipt. So a batch ends on bytes just
received (a sample as a rule; an ACK or a part of a line, or a read timeout, now and then), and the clock
mapping still sees least-delayed receipts; the wake-ups fall from one per burst to two per batch, and the
publishes come in a burst (together most of a 250 Hz node's CPU). A frame waits at most 1.5 ``read_batch_s``
plus the next burst (a sample period, at most the read timeout). On sim time the oldest frame of a batch is
late by up to 1.5 ``read_batch_s`` times the real-time factor in plant time, and the mapper's jump rule resets
the fit when 50 samples in a row are later than its ``jump_s`` (0.5 s): at the 20 ms maximum that is above
about 20x at 250 Hz (15x at 1 kHz).
"""

from __future__ import annotations

import contextlib
import random
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import serial

from airdamper_rig.devices.clock_mapping import ClockMapper
from airdamper_rig.devices.protocol import (
    SEQ_MODULUS,
    CamSample,
    Command,
    DeviceFrame,
    Fault,
    Identify,
    IdentifyQuery,
    LineParser,
    LvdtSample,
    Nak,
    Ping,
    PressureSample,
    SetRate,
    encode,
)
from airdamper_rig.devices.serial_read import burst_reader, reads_fd

SAMPLE_TYPES = (LvdtSample, CamSample, PressureSample)
BAUDRATE = 1_000_000  # the protocol's line rate (README); ptys and sockets ignore it
READ_ERRORS = (serial.SerialException, OSError, TypeError)  # a read of a port that vanished or was closed
MAX_READ_BATCH_S = 0.02  # 1.5x of it at 2 kHz is 60 LVDT lines, 1.9 kB: within a tty's 4 KiB buffer


class SequenceTracker:
    """Counts samples lost from 16-bit sequence gaps; a jump back to 0 is a device restart, not a loss."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.dropped = 0
        self.restarts = 0

    def reset(self) -> None:
        self.last = None

    def update(self, seq: int) -> bool:
        """Account for one sample; return True when it shows a device restart."""
        last, self.last = self.last, seq
        if last is None:
            return False
        gap = (seq - last - 1) % SEQ_MODULUS
        if gap == 0:
            return False
        if seq == 0 or gap > SEQ_MODULUS // 2:  # restarted, or an old/duplicated frame
            self.restarts += seq == 0
            return seq == 0
        self.dropped += gap
        return False


@dataclass
class DriverStats:
    """A snapshot of a driver's health (what the nodes put on /diagnostics)."""

    port: str
    connected: bool
    frames: int
    samples: int
    dropped: int
    restarts: int
    clock_resets: int
    reconnects: int
    write_errors: int
    unclocked: int
    parse_errors: dict[str, int] = field(default_factory=dict)
    last_parse_error: str = ""
    last_nak: str = ""
    last_fault: str = ""
    last_error: str = ""
    identity: Identify | None = None
    seconds_since_data: float = float("inf")  # any frame (ACKs included) [s, steady clock]
    seconds_since_sample: float = float("inf")  # a sample frame [s, steady clock]
    last_sample_stamp_s: float | None = None  # ROS time of the newest sample [s]
    commanded_rate_hz: float | None = None  # the last RATE the host sent
    boots: int = 0  # unsolicited IDN frames: the board (re)booted

    @property
    def parse_error_count(self) -> int:
        return sum(self.parse_errors.values())


class BoardDriver:
    """Owns the serial port of one board; see the module docstring."""

    def __init__(
        self,
        port: str,
        on_frame: Callable[[DeviceFrame, float], None],
        *,
        host_time_s: Callable[[], float | None] = time.time,
        setup: Sequence[Command] = (),
        baudrate: int = BAUDRATE,
        keepalive_s: float = 0.2,
        read_timeout_s: float = 0.05,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 2.0,
        clock_quantile: float = 0.01,
        mapper: ClockMapper | None = None,
        on_connect: Callable[[], None] | None = None,
        read_batch_s: float = 0.0,
    ) -> None:
        if not port:
            raise ValueError("port must name a serial device or pyserial URL, got ''")
        if not 0.0 <= read_batch_s <= MAX_READ_BATCH_S:
            raise ValueError(f"read_batch_s must be in [0, {MAX_READ_BATCH_S}] s, got {read_batch_s!r}")
        self.port = port
        self._on_frame = on_frame
        self._on_connect = on_connect  # called in the read thread after each (re)connect, before any read
        self._host_time_s = host_time_s
        self._setup = list(setup)
        self._baudrate = baudrate
        self._keepalive_s = keepalive_s
        self._read_timeout_s = read_timeout_s
        self._read_batch_s = read_batch_s
        self._batch_random = random.Random()
        self._backoff = (backoff_initial_s, backoff_max_s)
        self._keepalive: Command = Ping()
        self._serial: serial.Serial | None = None
        self._write_lock = threading.Lock()
        self._stats_lock = threading.Lock()
        self._stop = threading.Event()
        self._parser = LineParser("device")
        self.mapper = ClockMapper(quantile=clock_quantile) if mapper is None else mapper
        self.sequence = SequenceTracker()
        self._frames = self._samples = self._reconnects = self._write_errors = self._unclocked = 0
        self._last_data = self._last_sample = -float("inf")
        self._last_sample_stamp_s: float | None = None
        self._commanded_rate_hz: float | None = None
        self._identify_pending = 0  # IDN answers still expected (any other IDN is a boot)
        self._boots = 0
        self._last_write = -float("inf")
        self._last_nak = self._last_fault = self._last_error = ""
        self._identity: Identify | None = None
        self._thread = threading.Thread(target=self._run, name=f"driver {port}", daemon=True)

    # ---- public API --------------------------------------------------------------------------------------
    def start(self) -> BoardDriver:
        self._thread.start()
        return self

    def close(self, final: Command | None = None) -> None:
        """Stop the read thread; send ``final`` (e.g. STOP) first if connected."""
        if final is not None:
            self.send(final)
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self._close_port()

    @property
    def connected(self) -> bool:
        return self._serial is not None

    def set_setup(self, commands: Sequence[Command]) -> None:
        """Commands sent after every (re)connect, e.g. the sample rate."""
        self._setup = list(commands)

    def set_keepalive(self, command: Command) -> None:
        """The command re-sent every ``keepalive_s`` (the current actuator setpoint)."""
        self._keepalive = command

    def command(self, command: Command, keepalive: Command | None = None) -> bool:
        """Send an actuator command now and keep re-sending it (or ``keepalive``) every ``keepalive_s``."""
        self.set_keepalive(command if keepalive is None else keepalive)
        return self.send(command)

    def send(self, command: Command) -> bool:
        """Write one command now; False when not connected or the write failed (counted)."""
        ser = self._serial
        if ser is None:
            return False
        try:
            with self._write_lock:
                ser.write(encode(command))
                self._last_write = time.monotonic()
            if isinstance(command, SetRate):
                self._commanded_rate_hz = command.sample_rate_hz
            elif isinstance(command, IdentifyQuery):
                self._identify_pending += 1
            return True
        except (serial.SerialException, OSError) as exc:
            self._write_errors += 1
            self._last_error = f"write: {exc}"[:120]
            return False

    def stats(self) -> DriverStats:
        with self._stats_lock:
            return DriverStats(
                port=self.port,
                connected=self.connected,
                frames=self._frames,
                samples=self._samples,
                dropped=self.sequence.dropped,
                restarts=self.sequence.restarts,
                clock_resets=self.mapper.resets,
                reconnects=self._reconnects,
                write_errors=self._write_errors,
                unclocked=self._unclocked,
                parse_errors=dict(self._parser.errors),
                last_parse_error=self._parser.last_error,
                last_nak=self._last_nak,
                last_fault=self._last_fault,
                last_error=self._last_error,
                identity=self._identity,
                seconds_since_data=time.monotonic() - self._last_data,
                seconds_since_sample=time.monotonic() - self._last_sample,
                last_sample_stamp_s=self._last_sample_stamp_s,
                commanded_rate_hz=self._commanded_rate_hz,
                boots=self._boots,
            )

    # ---- read thread -------------------------------------------------------------------------------------
    def _run(self) -> None:
        delay = self._backoff[0]
        first = True
        while not self._stop.is_set():
            if not self._open(first):
                self._stop.wait(delay)
                # before the first connect the port may only not exist yet (a node started beside the sim
                # plant that creates it): keep the first pace; the backoff is for reconnects
                if not first:
                    delay = min(2 * delay, self._backoff[1])
                continue
            first = False
            delay = self._backoff[0]
            self._read_until_error()
            self._close_port()

    def _open(self, first: bool) -> bool:
        try:
            ser: serial.Serial = serial.serial_for_url(
                self.port, baudrate=self._baudrate, timeout=self._read_timeout_s, write_timeout=0.5
            )
            ser.reset_input_buffer()
        except (serial.SerialException, OSError, ValueError) as exc:
            self._last_error = f"open: {exc}"[:160]
            return False
        if not first:
            self._reconnects += 1
        self._serial = ser
        self._parser.resync()
        self._identify_pending = 0
        self.sequence.reset()
        self.mapper.reset(count=False)
        if self._on_connect is not None:
            self._on_connect()
        self._send_setup()
        return True

    def _send_setup(self, identify: bool = True) -> None:
        """The setup commands (RATE ...) and the keepalive, after an IDN query unless answering one: after a
        (re)connect, a sequence restart or any IDN."""
        for command in [IdentifyQuery()] * identify + [*self._setup, self._keepalive]:
            self.send(command)

    def _read_until_error(self) -> None:
        ser = self._serial
        if ser is None:
            return
        try:
            read_burst = burst_reader(ser, self._read_timeout_s)  # one pass (stamp, parse, hand-off) a burst
            # batches only where the fd is read: pyserial's socket:// read takes about 2 bytes a call
            batching = self._read_batch_s > 0.0 and reads_fd(ser)
            take_waiting = burst_reader(ser, 0.0) if batching else None
        except (serial.SerialException, OSError, ValueError) as exc:  # fileno or poll of a closing port
            self._last_error = f"read: {exc}"[:160]
            return
        gathered = b""  # bytes of the batch so far, handled with the next fresh burst
        while not self._stop.is_set():
            try:
                data = read_burst()
            except READ_ERRORS as exc:
                if gathered:  # taken before the device went: still handled
                    self._handle(gathered, self._host_time_s())
                self._last_error = f"read: {exc}"[:160]
                return
            now = time.monotonic()
            if data or gathered:  # a board that fell silent after a gather still gets its frames handled
                self._handle(gathered + data, self._host_time_s())
                gathered = b""
            if data:
                self._last_data = now
            if now - self._last_write >= self._keepalive_s:
                self.send(self._keepalive)
            if data and take_waiting is not None:
                try:
                    gathered = self._gather(take_waiting, now)
                except READ_ERRORS as exc:
                    self._last_error = f"read: {exc}"[:160]
                    return

    def _gather(self, take_waiting: Callable[[], bytes], read_at: float) -> bytes:
        """The bytes that came in ``read_batch_s`` (0.5-1.5x at random) after the read at ``read_at`` [s,
        steady clock]; b"" when stopped meanwhile."""
        span = self._read_batch_s * self._batch_random.uniform(0.5, 1.5)
        remaining = read_at + span - time.monotonic()
        if remaining > 0.0 and self._stop.wait(remaining):
            return b""
        return take_waiting()

    def _handle(self, data: bytes, host_time_s: float | None) -> None:
        """Stamp every frame of one read, then hand them on: the consumer's work on one frame (it may
        publish) must not delay the clock mapper's receipt time of the next."""
        with self._stats_lock:
            frames = self._parser.feed(data)
        for frame, stamp in self._stamped(frames, host_time_s):
            try:
                self._on_frame(frame, stamp)
            except Exception as exc:  # a consumer bug must not kill the read thread
                self._last_error = f"on_frame: {exc!r}"[:160]

    def _stamped(
        self, frames: list[DeviceFrame], host_time_s: float | None
    ) -> list[tuple[DeviceFrame, float]]:
        """The frames of one read with their host time [s]; none while there is no host time yet."""
        stamped = []
        for frame in frames:
            self._frames += 1
            if isinstance(frame, Identify):  # before the clock check: a board that boots is set up at once
                self._on_identity(frame)
            restarted = isinstance(frame, SAMPLE_TYPES) and self.sequence.update(frame.seq)
            if host_time_s is None:
                self._unclocked += 1
                continue
            stamp = host_time_s
            if isinstance(frame, SAMPLE_TYPES):
                self._samples += 1
                if restarted:
                    self.mapper.reset()
                    self._send_setup()  # a rebooted board runs its boot rate, not the commanded one
                stamp = self.mapper.map(frame.device_time_us, host_time_s)
                self._last_sample = time.monotonic()
                self._last_sample_stamp_s = stamp
            elif isinstance(frame, Nak):
                self._last_nak = f"{frame.command}: {frame.reason}"
            elif isinstance(frame, Fault):
                self._last_fault = f"{frame.code}: {frame.text}"
            stamped.append((frame, stamp))
        return stamped

    def _on_identity(self, frame: Identify) -> None:
        """Every IDN gets the setup again: a real board may boot (DTR reset, bootloader) after the port
        opened and lose what was sent before. An IDN nobody asked for is counted as a boot."""
        self._identity = frame
        if self._identify_pending > 0:
            self._identify_pending -= 1
        else:
            self._boots += 1
        self._send_setup(identify=False)

    def _close_port(self) -> None:
        ser, self._serial = self._serial, None
        if ser is not None:
            with contextlib.suppress(Exception):
                ser.close()
