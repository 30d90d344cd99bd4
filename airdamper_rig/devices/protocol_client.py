"""A bare protocol client of one board (pyserial + LineParser), for tests and benchmarks that talk to a board
directly, below the BoardDriver: write commands or raw bytes, read every frame with its receipt time."""

from __future__ import annotations

import time
from collections.abc import Callable

import serial

from airdamper_rig.devices.driver import BAUDRATE
from airdamper_rig.devices.protocol import Command, DeviceFrame, LineParser, encode


class ProtocolClient:
    """``port``: anything ``serial.serial_for_url`` opens. Reads never block."""

    def __init__(self, port: str) -> None:
        self.serial = serial.serial_for_url(port, baudrate=BAUDRATE, timeout=0)
        self.parser = LineParser("device")
        self.parser.resync()  # the open flushed the port's input, maybe in the middle of a line
        self.received: list[tuple[float, DeviceFrame]] = []  # (monotonic receipt time, frame), every frame
        self._unread: list[DeviceFrame] = []  # frames read after the one a wait_for returned at

    def send(self, command: Command) -> None:
        self.serial.write(encode(command))

    def write(self, data: bytes) -> None:
        self.serial.write(data)

    def read(self) -> list[DeviceFrame]:
        """The frames completed by what has arrived (recorded in ``received`` too)."""
        frames, self._unread = self._unread, []
        while data := self.serial.read(65536):
            now = time.monotonic()
            new = self.parser.feed(data)
            self.received += [(now, f) for f in new]
            frames += new
        return frames

    def wait_for(
        self, predicate: Callable[[DeviceFrame], bool], timeout_s: float, poll_s: float = 0.0005
    ) -> list[DeviceFrame]:
        """Read until a frame satisfies ``predicate`` (it is the last returned; the frames that came with it
        and after it are returned by the next read); TimeoutError otherwise."""
        frames: list[DeviceFrame] = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            batch = self.read()
            for i, frame in enumerate(batch):
                frames.append(frame)
                if predicate(frame):
                    self._unread = batch[i + 1 :]
                    return frames
            time.sleep(poll_s)
        raise TimeoutError(f"no matching frame within {timeout_s} s (got {len(frames)} others)")

    def collect(
        self, seconds: float, keepalive: Command | None = None, keepalive_s: float = 0.2
    ) -> list[DeviceFrame]:
        """Every frame for ``seconds``, sending ``keepalive`` every ``keepalive_s`` (the board's watchdog)."""
        frames: list[DeviceFrame] = []
        end = time.monotonic() + seconds
        last = -1e9
        while (now := time.monotonic()) < end:
            if keepalive is not None and now - last >= keepalive_s:
                self.send(keepalive)
                last = now
            frames += self.read()
            time.sleep(0.002)
        return frames

    def close(self) -> None:
        self.serial.close()

    def __enter__(self) -> ProtocolClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
