"""Several boards streamed at once for the commissioning tools (no ROS): what each sent, on its own clock.

A :class:`BoardSession` owns one :class:`~airdamper_rig.devices.driver.BoardDriver` per node (reconnect,
keepalive, setup at every IDN) and keeps every sample with its receipt time. Waits are counted in the
board's own device time (plant time on the simulated rig, at any real-time factor), with a wall-clock
limit. Closing it, on any way out (Ctrl-C included), sends STOP to every board: cam stopped, valve closed;
the boards' own 1 s watchdogs do the same if the host dies.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from airdamper_rig.devices.driver import BoardDriver, DriverStats
from airdamper_rig.devices.protocol import (
    DEVICE_TIME_MODULUS_US,
    CamSample,
    Command,
    DeviceFrame,
    Identify,
    LvdtSample,
    PressureSample,
    Sample,
    SetRate,
    Stop,
)

SAMPLE_TYPES = (LvdtSample, CamSample, PressureSample)


class SessionError(RuntimeError):
    """A board stopped answering, or a wait ran out of wall time: one line."""


@dataclass(frozen=True)
class Received:
    """One sample and when the host got it [s, time.time()]."""

    sample: Sample
    receipt_s: float


class BoardSession:
    """Drivers for ``ports`` (node -> port), each sent ``RATE`` (``rates_hz``) at every (re)connect."""

    def __init__(
        self,
        ports: Mapping[str, str],
        rates_hz: Mapping[str, float] = {},
        *,
        host_time_s: Callable[[], float] = time.time,
    ) -> None:
        self._lock = threading.Lock()
        self._received: dict[str, list[Received]] = {node: [] for node in ports}
        self._host_time_s = host_time_s
        self.drivers: dict[str, BoardDriver] = {}
        try:
            for node, port in ports.items():
                setup: list[Command] = [SetRate(rates_hz[node])] if node in rates_hz else []
                self.drivers[node] = BoardDriver(
                    port, self._on_frame_of(node), host_time_s=host_time_s, setup=setup
                ).start()
        except Exception:
            self.close()
            raise

    def _on_frame_of(self, node: str) -> Callable[[DeviceFrame, float], None]:
        def on_frame(frame: DeviceFrame, stamp_s: float) -> None:
            if isinstance(frame, SAMPLE_TYPES):
                with self._lock:
                    self._received[node].append(Received(frame, time.time()))

        return on_frame

    # ---- what came ------------------------------------------------------------------------------------
    def count(self, node: str) -> int:
        """Samples received from ``node`` so far (a mark for :meth:`since`)."""
        with self._lock:
            return len(self._received[node])

    def since(self, node: str, mark: int = 0) -> list[Received]:
        with self._lock:
            return list(self._received[node][mark:])

    def samples(self, node: str, mark: int = 0) -> list[Sample]:
        return [r.sample for r in self.since(node, mark)]

    def identity(self, node: str) -> Identify | None:
        return self.drivers[node].stats().identity

    def stats(self, node: str) -> DriverStats:
        return self.drivers[node].stats()

    # ---- waiting --------------------------------------------------------------------------------------
    def wait_identity(self, node: str, timeout_s: float) -> Identify | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            identity = self.identity(node)
            if identity is not None:
                return identity
            time.sleep(0.05)
        return None

    def collect(self, node: str, device_s: float, timeout_s: float) -> list[Sample]:
        """The samples of the next ``device_s`` seconds of ``node``'s device time; SessionError when they do
        not come within ``timeout_s`` wall seconds."""
        mark = self.count(node)
        self.wait_device_time(node, device_s, timeout_s, mark)
        return self.samples(node, mark)

    def wait_device_time(self, node: str, device_s: float, timeout_s: float, mark: int | None = None) -> None:
        """Block until ``device_s`` seconds of ``node``'s device time passed after ``mark`` (default: now)."""
        start = self.count(node) if mark is None else mark
        deadline = time.monotonic() + timeout_s
        while True:
            got = self.samples(node, start)
            if len(got) >= 2 and device_span_s(got) >= device_s:
                return
            if time.monotonic() > deadline:
                stats = self.stats(node)
                why = "not connected" if not stats.connected else f"{len(got)} samples"
                raise SessionError(
                    f"{node} ({stats.port}): {device_s:g} s of samples did not come in {timeout_s:g} s "
                    f"({why})"
                )
            time.sleep(0.02)

    # ---- commands -------------------------------------------------------------------------------------
    def command(self, node: str, command: Command) -> bool:
        """Send an actuator command now and keep it alive (the driver re-sends it for the watchdog)."""
        return self.drivers[node].command(command)

    def stop_all(self) -> None:
        """STOP to every board (cam off, valve closed), then keep the links alive with PING."""
        for driver in self.drivers.values():
            with contextlib.suppress(Exception):
                driver.command(Stop())

    def close(self) -> None:
        for driver in self.drivers.values():
            with contextlib.suppress(Exception):
                driver.close(final=Stop())
        self.drivers = {}

    def __enter__(self) -> BoardSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def device_seconds(samples: Sequence[Sample]) -> np.ndarray:
    """Device time of each sample [s] from the first, unwrapped (the 32-bit microsecond counter wraps)."""
    raw = np.array([s.device_time_us for s in samples], dtype=np.int64)
    if raw.size == 0:
        return np.zeros(0)
    steps = np.diff(raw) % DEVICE_TIME_MODULUS_US
    return np.concatenate(([0.0], np.cumsum(steps) * 1e-6))


def device_span_s(samples: Sequence[Sample]) -> float:
    return float(device_seconds(samples)[-1]) if samples else 0.0
