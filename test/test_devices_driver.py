"""The pyserial driver against emulated boards on real ptys: unplug/replug, gaps, garbage, watchdog."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from airdamper_rig.devices.driver import BoardDriver, SequenceTracker
from airdamper_rig.devices.emulators import DeviceClock, LvdtBoard, PressureBoard
from airdamper_rig.devices.protocol import LvdtSample, PressureSample, SetRate, SetValve, Stop


def wait_for(predicate: Callable[[], bool], timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.02)


class Plant:
    """Emits a known ramp from a board at its sample rate in a thread (plant time = steady clock)."""

    def __init__(self, board: LvdtBoard | PressureBoard) -> None:
        self.board = board
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.t0 = time.monotonic()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        next_t = 0.0
        while not self.stop.is_set():
            t = time.monotonic() - self.t0
            with self.lock:
                self.board.service()
                while next_t <= t:
                    if isinstance(self.board, LvdtBoard):
                        self.board.emit(next_t, 1e-3 * (int(next_t * 100) % 7))
                    else:
                        self.board.emit(next_t, 2e5 + 1e3 * self.board.valve_command)
                    next_t += 1.0 / self.board.sample_rate_hz
            time.sleep(0.004)

    def swap(self, board) -> None:
        with self.lock:
            self.board = board

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.board.close()


@pytest.fixture
def link(tmp_path: Path) -> Path:
    return tmp_path / "devices" / "lvdt_base"


@pytest.fixture
def lvdt_plant(link: Path) -> Iterator[Plant]:
    plant = Plant(LvdtBoard("lvdt_base", link_path=link, clock=DeviceClock(offset_s=5.0, drift_ppm=30)))
    yield plant
    plant.close()


def collect_driver(port: str, **kwargs) -> tuple[BoardDriver, list]:
    frames: list = []
    driver = BoardDriver(
        port, lambda f, stamp: frames.append((f, stamp)), host_time_s=time.monotonic, **kwargs
    )
    return driver.start(), frames


def samples(frames: list) -> list:
    return [f for f, _ in frames if isinstance(f, LvdtSample | PressureSample)]


def test_driver_reads_identifies_and_sets_rate(lvdt_plant: Plant) -> None:
    driver, frames = collect_driver(lvdt_plant.board.port, setup=[SetRate(500.0)])
    try:
        wait_for(lambda: len(samples(frames)) > 500)
        assert lvdt_plant.board.sample_rate_hz == 500.0
        stats = driver.stats()
        assert stats.identity is not None and stats.identity.name == "lvdt_base"
        assert stats.parse_error_count == 0 and stats.dropped == 0
        valid = {round(1e-3 * k / LvdtBoard.meters_per_count) for k in range(7)}
        assert {s.counts for s in samples(frames)} <= valid
        assert lvdt_plant.board.host_connected
    finally:
        driver.close()


def test_unplug_replug_reconnects_and_keeps_reading(lvdt_plant: Plant, link: Path) -> None:
    driver, frames = collect_driver(str(link), backoff_initial_s=0.05, backoff_max_s=0.5)
    try:
        wait_for(lambda: len(samples(frames)) > 100)
        old = lvdt_plant.board
        lvdt_plant.swap(LvdtBoard("lvdt_base", link_path=link, clock=DeviceClock(offset_s=100.0)))
        old.close()  # the cable is pulled: the old pty vanishes
        wait_for(lambda: driver.stats().reconnects >= 1)
        n = len(samples(frames))
        wait_for(lambda: len(samples(frames)) > n + 200)
        assert driver.stats().connected
        assert driver.stats().parse_error_count == 0
    finally:
        driver.close()


def test_disconnect_fault_and_clear_replugs(lvdt_plant: Plant) -> None:
    driver, frames = collect_driver(lvdt_plant.board.port, backoff_initial_s=0.05, backoff_max_s=0.5)
    try:
        wait_for(lambda: len(samples(frames)) > 100)
        with lvdt_plant.lock:
            lvdt_plant.board.inject_fault("disconnect")
        time.sleep(0.5)
        with lvdt_plant.lock:
            lvdt_plant.board.clear_faults()
        wait_for(lambda: driver.stats().reconnects >= 1)
        n = len(samples(frames))
        wait_for(lambda: len(samples(frames)) > n + 100)
    finally:
        driver.close()


def test_sequence_gaps_are_counted_exactly(lvdt_plant: Plant) -> None:
    driver, frames = collect_driver(lvdt_plant.board.port)
    try:
        wait_for(lambda: len(samples(frames)) > 100)
        with lvdt_plant.lock:
            lvdt_plant.board.inject_fault("drop", count=7)
        n = len(samples(frames))
        wait_for(lambda: len(samples(frames)) > n + 100)
        assert driver.stats().dropped == 7
    finally:
        driver.close()


def test_garbage_and_bad_checksums_are_counted_never_delivered(lvdt_plant: Plant) -> None:
    driver, frames = collect_driver(lvdt_plant.board.port)
    try:
        wait_for(lambda: len(samples(frames)) > 50)
        with lvdt_plant.lock:
            lvdt_plant.board.inject_fault("garbage", probability=0.3)
            lvdt_plant.board.inject_fault("bad_checksum", probability=0.2)
        n = len(samples(frames))
        wait_for(lambda: len(samples(frames)) > n + 300)
        stats = driver.stats()
        assert stats.parse_errors["bad_checksum"] > 10
        assert stats.parse_error_count > 50
        valid = {round(1e-3 * k / LvdtBoard.meters_per_count) for k in range(7)}
        assert {s.counts for s in samples(frames)} <= valid
        assert stats.dropped > 0  # frames eaten by the faults show up as sequence gaps
    finally:
        driver.close()


def test_restart_is_detected_and_the_clock_refitted(lvdt_plant: Plant) -> None:
    driver, frames = collect_driver(lvdt_plant.board.port)
    try:
        wait_for(lambda: len(samples(frames)) > 100)
        with lvdt_plant.lock:
            lvdt_plant.board.inject_fault("restart")
        wait_for(lambda: driver.stats().restarts == 1)
        n = len(frames)
        wait_for(lambda: len(frames) > n + 100)
        stamps = [stamp for f, stamp in frames[n:] if isinstance(f, LvdtSample)]
        assert abs(stamps[-1] - time.monotonic()) < 1.0  # stamps stay on the host clock through the reset
        assert driver.stats().dropped == 0
    finally:
        driver.close()


def test_valve_keepalive_and_board_watchdog(tmp_path: Path) -> None:
    plant = Plant(PressureBoard("pressure", link_path=tmp_path / "pressure", watchdog_s=0.5))
    driver, frames = collect_driver(plant.board.port, keepalive_s=0.1)
    try:
        driver.set_keepalive(SetValve(0.5))
        driver.send(SetValve(0.5))
        wait_for(lambda: plant.board.valve_command == 0.5)
        time.sleep(1.2)  # keepalives hold the command well past the board's 0.5 s watchdog
        assert plant.board.valve_command == 0.5
        wait_for(lambda: any(isinstance(f, PressureSample) and f.valve_command == 0.5 for f, _ in frames))
        driver.close(final=Stop())
        wait_for(lambda: plant.board.valve_command == 0.0)
        # without STOP, host silence alone makes the board safe
        driver2, _ = collect_driver(plant.board.port, keepalive_s=0.1)
        driver2.set_keepalive(SetValve(-0.3))
        wait_for(lambda: plant.board.valve_command == -0.3)
        driver2._stop.set()  # the host process dies: no STOP, no keepalive
        driver2._thread.join(2)
        wait_for(lambda: plant.board.valve_command == 0.0 and not plant.board.host_connected)
        driver2.close()
    finally:
        driver.close()
        plant.close()


def test_sequence_tracker_wraps_and_restarts() -> None:
    tracker = SequenceTracker()
    for seq in [65533, 65534, 65535, 0, 1, 4]:
        assert not tracker.update(seq)
    assert tracker.dropped == 2
    assert tracker.update(0) and tracker.restarts == 1


def test_bad_port_is_a_clear_error_and_retries_quietly(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="port"):
        BoardDriver("", lambda f, s: None)
    driver, _ = collect_driver(str(tmp_path / "nothing"), backoff_initial_s=0.02, backoff_max_s=0.05)
    try:
        wait_for(lambda: "open" in driver.stats().last_error)
        assert not driver.connected
    finally:
        driver.close()
