"""The driver's burst read on real ptys and a real socket: whole bursts, split lines, a vanishing device,
garbage, and pyserial kept for ports without a tty fd."""

from __future__ import annotations

import contextlib
import os
import socket
import termios
import threading
import time
import tty
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import serial
from conftest import wait_until

from airdamper_rig.devices.driver import BoardDriver
from airdamper_rig.devices.protocol import LvdtSample, encode
from airdamper_rig.devices.serial_read import FdBurstReader, burst_reader

TIMEOUT_S = 0.05


@dataclass
class Pty:
    """A raw pty: ``master`` is the board's end, ``path`` the device the host opens."""

    master: int
    slave: int
    path: str

    def write(self, data: bytes) -> None:
        os.write(self.master, data)

    def unplug(self) -> None:
        """The device vanishes: the board's end closes (the host's next read fails)."""
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def make_pty() -> Pty:
    master, slave = os.openpty()
    tty.setraw(slave, termios.TCSANOW)
    attrs = termios.tcgetattr(slave)
    attrs[3] &= ~termios.ECHO
    termios.tcsetattr(slave, termios.TCSANOW, attrs)
    return Pty(master, slave, os.ttyname(slave))


@pytest.fixture
def pty() -> Iterator[Pty]:
    link = make_pty()
    yield link
    link.unplug()


@pytest.fixture
def port(pty: Pty) -> Iterator[serial.Serial]:
    opened = serial.serial_for_url(pty.path, timeout=TIMEOUT_S)
    yield opened
    opened.close()


def lvdt_line(seq: int) -> bytes:
    return encode(LvdtSample(seq, 1000 * seq, seq % 100))


def reads_the_fd(port: serial.Serial) -> bool:
    return isinstance(getattr(burst_reader(port, TIMEOUT_S), "__self__", None), FdBurstReader)


def test_a_tty_is_read_from_its_fd_and_other_ports_through_pyserial(
    pty: Pty, port: serial.Serial, tmp_path: Path
) -> None:
    assert reads_the_fd(port)
    server = socket.create_server(("127.0.0.1", 0))
    with server, serial.serial_for_url(f"socket://127.0.0.1:{server.getsockname()[1]}", timeout=0.05) as s:
        assert not reads_the_fd(s)
    with serial.serial_for_url(f"spy://{pty.path}?file={tmp_path / 'spy.txt'}", timeout=0.05) as spy:
        assert not reads_the_fd(spy)  # its read logs what it reads: not bypassed
        pty.write(lvdt_line(1))
        got = b""
        while len(got) < len(lvdt_line(1)):
            got += burst_reader(spy, TIMEOUT_S)()
        assert got == lvdt_line(1)


def test_one_read_takes_the_whole_burst(pty: Pty, port: serial.Serial) -> None:
    burst = b"".join(lvdt_line(seq) for seq in range(100))  # ~2 kB: under the pty buffer (4 kB)
    pty.write(burst)
    time.sleep(0.05)
    read = burst_reader(port, TIMEOUT_S)
    assert read() == burst
    assert read() == b""  # nothing left: a timeout


def test_a_timeout_returns_nothing_after_the_read_timeout(port: serial.Serial) -> None:
    read = burst_reader(port, TIMEOUT_S)
    start = time.monotonic()
    assert read() == b""
    assert TIMEOUT_S * 0.8 <= time.monotonic() - start < TIMEOUT_S + 0.5


def test_a_partial_line_is_returned_as_it_is(pty: Pty, port: serial.Serial) -> None:
    line = lvdt_line(7)
    read = burst_reader(port, TIMEOUT_S)
    pty.write(line[:9])
    assert read() == line[:9]
    pty.write(line[9:])
    assert read() == line[9:]


def test_the_fd_and_pyserial_paths_read_the_same_bytes(pty: Pty, port: serial.Serial) -> None:
    chunks = [lvdt_line(1), lvdt_line(2)[:5], lvdt_line(2)[5:] + lvdt_line(3), b"\x00\xff garbage\r\n"]
    for reader in (burst_reader(port, TIMEOUT_S), lambda: port.read(max(1, port.in_waiting))):
        got = b""
        for chunk in chunks:
            pty.write(chunk)
            time.sleep(0.01)
            got += reader()
        assert got == b"".join(chunks)


def unplug_error(pty: Pty, read: Callable[[], bytes]) -> str:
    """The error ``read``, blocked in a wait of 2 s, ends with when the device vanishes 0.1 s in."""
    threading.Timer(0.1, pty.unplug).start()
    start = time.monotonic()
    with pytest.raises(serial.SerialException) as raised:
        while read() == b"" and time.monotonic() - start < 1.5:
            pass
    assert time.monotonic() - start < 1.5  # woken by the hang-up, not by the timeout
    return str(raised.value)


def test_a_vanishing_device_ends_a_blocked_read_with_pyserials_error(pty: Pty) -> None:
    with serial.serial_for_url(pty.path, timeout=2.0) as port:
        fd_error = unplug_error(pty, burst_reader(port, 2.0))
    other = make_pty()
    try:
        with serial.serial_for_url(other.path, timeout=2.0) as port:
            pyserial_error = unplug_error(other, lambda: port.read(max(1, port.in_waiting)))
    finally:
        other.unplug()
    assert fd_error == pyserial_error


def test_a_closed_port_is_not_read(port: serial.Serial) -> None:
    read = burst_reader(port, TIMEOUT_S)
    port.close()
    with pytest.raises(serial.PortNotOpenError):
        read()


def test_the_pyserial_path_reads_a_socket_and_sees_it_close() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    with server, serial.serial_for_url(f"socket://127.0.0.1:{server.getsockname()[1]}", timeout=0.05) as s:
        peer, _ = server.accept()
        read = burst_reader(s, TIMEOUT_S)
        sent = lvdt_line(1) + lvdt_line(2)
        peer.sendall(sent)
        got = b""
        while len(got) < len(sent):  # pyserial's socket in_waiting says 1 while anything is there
            got += read()
        assert got == sent
        peer.close()
        with pytest.raises(serial.SerialException):
            for _ in range(100):
                read()


# ---- through the driver ------------------------------------------------------------------------------------
def start_driver(pty: Pty, port: str | None = None) -> tuple[BoardDriver, list[LvdtSample]]:
    """A driver on ``port`` (default: the pty's device), once it reads (the board saw its IDN query)."""
    frames: list[LvdtSample] = []

    def on_frame(frame: object, _stamp: float) -> None:
        if isinstance(frame, LvdtSample):
            frames.append(frame)

    driver = BoardDriver(
        port or pty.path, on_frame, host_time_s=time.monotonic, backoff_initial_s=0.05, backoff_max_s=0.2
    ).start()
    assert wait_until(lambda: b"IDN" in os.read(pty.master, 4096), 10.0, interval_s=0.02)  # reading now
    return driver, frames


def test_lines_split_across_reads_become_one_frame_each(pty: Pty) -> None:
    driver, frames = start_driver(pty)
    try:
        stream = b"".join(lvdt_line(seq) for seq in range(50))
        for start in range(0, len(stream), 7):  # every line split, some in three reads
            pty.write(stream[start : start + 7])
            time.sleep(0.002)
        assert wait_until(lambda: len(frames) == 50, 10.0)
        assert [f.seq for f in frames] == list(range(50))
        stats = driver.stats()
        assert stats.parse_error_count == 0 and stats.dropped == 0
    finally:
        driver.close()


def test_garbage_in_a_burst_is_counted_and_the_frames_around_it_kept(pty: Pty) -> None:
    driver, frames = start_driver(pty)
    try:
        pty.write(lvdt_line(1) + b"\x00\xffnoise\r\n" + b"$LVD,2,2000,2*00\r\n" + lvdt_line(2))
        assert wait_until(lambda: len(frames) == 2, 10.0)
        stats = driver.stats()
        assert [f.seq for f in frames] == [1, 2]
        assert stats.parse_errors["malformed"] == 1 and stats.parse_errors["bad_checksum"] == 1
    finally:
        driver.close()


def test_a_device_vanishing_mid_read_is_retried_and_the_replug_read(tmp_path: Path) -> None:
    first, link = make_pty(), tmp_path / "lvdt"
    link.symlink_to(first.path)
    driver, frames = start_driver(first, str(link))
    second = make_pty()
    try:
        first.write(lvdt_line(1) + lvdt_line(2)[:6])  # the device goes in the middle of a line
        assert wait_until(lambda: len(frames) == 1, 10.0)
        first.unplug()
        link.unlink()  # as udev removes a vanished device's link (its /dev/pts number is anyone's now)
        assert wait_until(lambda: driver.stats().last_error.startswith("open: "), 10.0)  # retrying
        assert not driver.connected and "\n" not in driver.stats().last_error
        link.symlink_to(second.path)  # replugged
        assert wait_until(lambda: driver.stats().reconnects == 1, 10.0)
        assert wait_until(lambda: b"IDN" in os.read(second.master, 4096), 10.0, interval_s=0.02)
        second.write(b"".join(lvdt_line(seq) for seq in range(10, 20)))
        assert wait_until(lambda: len(frames) == 11, 10.0)
        assert [f.seq for f in frames] == [1, *range(10, 20)]
    finally:
        driver.close()
        second.unplug()
