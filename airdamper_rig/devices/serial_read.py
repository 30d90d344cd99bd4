"""One burst of bytes from an open pyserial port: what the driver's read thread waits for.

A posix tty (a device or a pty) is read straight from its fd: one ``poll`` and one ``os.read`` of all that is
there, no ioctl. pyserial's own ``read(max(1, in_waiting))`` then ``in_waiting`` again costs a burst two
ioctls, two selects and two reads. Any other port (``socket://``, ``spy://`` and the other URL handlers) is
read through pyserial. Both raise ``serial.SerialException`` with pyserial's messages when the device
vanishes.
"""

from __future__ import annotations

import errno
import math
import os
import select
from collections.abc import Callable

import serial
from serial.serialposix import Serial as PosixSerial

READ_CHUNK_BYTES = 65536  # more than the tty's 4 KiB buffer: one read takes what is there
# errors that mean "nothing to read now", not a vanished device (os.read retries EINTR itself)
RETRY_ERRNOS = frozenset((errno.EAGAIN, errno.EWOULDBLOCK))
NO_DATA_MESSAGE = (  # pyserial's words for a port that polls readable but reads nothing
    "device reports readiness to read but returned no data (device disconnected or multiple access on port?)"
)

BurstReader = Callable[[], bytes]


def reads_fd(port: serial.Serial) -> bool:
    """Whether ``port`` is a posix tty read by pyserial's plain posix read: :func:`burst_reader` then reads
    its fd (not for subclasses that read in their own way: ``spy://`` logs, the poll and VTIME variants)."""
    return isinstance(port, PosixSerial) and type(port).read is PosixSerial.read


def burst_reader(port: serial.Serial, timeout_s: float) -> BurstReader:
    """A function that waits up to ``timeout_s`` [s] for data on ``port`` and returns all of it (b"" on a
    timeout; 0 on the fd path: what is there now): the fd fast path where :func:`reads_fd`, pyserial
    otherwise (there the wait is the port's own read timeout)."""
    if reads_fd(port):
        return FdBurstReader(port, timeout_s).read
    return lambda: _pyserial_burst(port)


def _pyserial_burst(port: serial.Serial) -> bytes:
    data: bytes = port.read(max(1, port.in_waiting))  # blocks for the first byte (or the port's read timeout)
    waiting = port.in_waiting if data else 0
    if waiting:  # the rest of the burst now: one pass (stamp, parse, hand-off) per burst
        data += port.read(waiting)
    return data


class FdBurstReader:
    """Reads a posix pyserial port's non-blocking fd directly; pyserial still opens, writes and closes it."""

    def __init__(self, port: PosixSerial, timeout_s: float) -> None:
        self._port = port
        self._fd: int = port.fileno()
        self._timeout_ms = max(0, math.ceil(timeout_s * 1000))  # ceil: a 0.4 ms timeout must not busy-loop
        self._poll = select.poll()
        self._poll.register(self._fd, select.POLLIN)

    def read(self) -> bytes:
        """All bytes waiting within the timeout, else b""; SerialException when the device is gone."""
        if not self._port.is_open:  # closed by another thread: its fd may already be someone else's
            raise serial.PortNotOpenError()
        if not self._poll.poll(self._timeout_ms):
            return b""
        if self._port.fd != self._fd:  # closed (and its number perhaps reused) while this thread waited
            raise serial.PortNotOpenError()
        try:
            data = os.read(self._fd, READ_CHUNK_BYTES)
        except OSError as exc:
            if exc.errno in RETRY_ERRNOS:
                return b""
            raise serial.SerialException(f"read failed: {exc}") from exc
        if not data:
            raise serial.SerialException(NO_DATA_MESSAGE)
        return data
