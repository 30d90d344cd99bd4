"""The pyserial driver against emulated boards on real ptys: unplug/replug, gaps, garbage, watchdog."""

from __future__ import annotations

import contextlib
import os
import random
import time
import tracemalloc
from collections import deque
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import BoardPlant, wait_until

from airdamper_rig.devices.driver import BoardDriver, SequenceTracker
from airdamper_rig.devices.emulators import (
    COMMAND_HISTORY,
    BoardEmulator,
    DeviceClock,
    LvdtBoard,
    PressureBoard,
)
from airdamper_rig.devices.protocol import (
    IdentifyQuery,
    LvdtSample,
    PressureSample,
    SetRate,
    SetValve,
    Stop,
    encode,
)


def ramp(board: BoardEmulator, t_s: float, dt_s: float) -> None:
    """A known ramp from an LVDT board, the valve command echoed by a pressure board."""
    if isinstance(board, LvdtBoard):
        board.emit(t_s, 1e-3 * (int(t_s * 100) % 7))
    else:
        board.emit(t_s, 2e5 + 1e3 * board.valve_command)


@pytest.fixture
def link(tmp_path: Path) -> Path:
    return tmp_path / "devices" / "lvdt_base"


@pytest.fixture
def lvdt_plant(link: Path) -> Iterator[BoardPlant]:
    board = LvdtBoard("lvdt_base", link_path=link, clock=DeviceClock(offset_s=5.0, drift_ppm=30))
    plant = BoardPlant(board, ramp)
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


def test_driver_reads_identifies_and_sets_rate(lvdt_plant: BoardPlant) -> None:
    driver, frames = collect_driver(lvdt_plant.board.port, setup=[SetRate(500.0)])
    try:
        assert wait_until(lambda: len(samples(frames)) > 500, 20.0)
        assert lvdt_plant.board.sample_rate_hz == 500.0
        stats = driver.stats()
        assert stats.identity is not None and stats.identity.name == "lvdt_base"
        assert stats.parse_error_count == 0 and stats.dropped == 0
        valid = {round(1e-3 * k / LvdtBoard.meters_per_count) for k in range(7)}
        assert {s.counts for s in samples(frames)} <= valid
        assert lvdt_plant.board.host_connected
    finally:
        driver.close()


def test_unplug_replug_reconnects_and_keeps_reading(lvdt_plant: BoardPlant, link: Path) -> None:
    driver, frames = collect_driver(str(link), backoff_initial_s=0.05, backoff_max_s=0.5)
    try:
        assert wait_until(lambda: len(samples(frames)) > 100, 20.0)
        old = lvdt_plant.board
        lvdt_plant.swap(LvdtBoard("lvdt_base", link_path=link, clock=DeviceClock(offset_s=100.0)))
        old.close()  # the cable is pulled: the old pty vanishes
        assert wait_until(lambda: driver.stats().reconnects >= 1, 20.0)
        n = len(samples(frames))
        assert wait_until(lambda: len(samples(frames)) > n + 200, 20.0)
        assert driver.stats().connected
        assert driver.stats().parse_error_count == 0
    finally:
        driver.close()


def test_disconnect_fault_and_clear_replugs(lvdt_plant: BoardPlant) -> None:
    driver, frames = collect_driver(lvdt_plant.board.port, backoff_initial_s=0.05, backoff_max_s=0.5)
    try:
        assert wait_until(lambda: len(samples(frames)) > 100, 20.0)
        with lvdt_plant.lock:
            lvdt_plant.board.inject_fault("disconnect")
        time.sleep(0.5)
        with lvdt_plant.lock:
            lvdt_plant.board.clear_faults()
        assert wait_until(lambda: driver.stats().reconnects >= 1, 20.0)
        n = len(samples(frames))
        assert wait_until(lambda: len(samples(frames)) > n + 100, 20.0)
    finally:
        driver.close()


def test_batched_reads_take_several_samples_each_and_lose_none(lvdt_plant: BoardPlant) -> None:
    """With ``read_batch_s`` each handled read holds about a batch of samples, none is lost or corrupt, and
    the frames a board sent just before it fell silent are handled at the next read timeout, not held for
    the next burst (the keepalive is slowed so that no ACK comes to flush them)."""
    handled_reads = []  # host_time_s is asked once per handled read

    def host_time_s() -> float:
        handled_reads.append(time.monotonic())
        return handled_reads[-1]

    plant_time = [0.0]

    def recorded_ramp(board: BoardEmulator, t_s: float, dt_s: float) -> None:
        plant_time[0] = t_s
        ramp(board, t_s, dt_s)

    with lvdt_plant.lock:
        lvdt_plant.physics = recorded_ramp
    frames: list = []
    driver = BoardDriver(
        lvdt_plant.board.port,
        lambda f, stamp: frames.append((f, stamp)),
        host_time_s=host_time_s,
        read_batch_s=0.02,
        keepalive_s=30.0,
    ).start()
    try:
        assert wait_until(lambda: len(samples(frames)) > 50, 20.0)
        reads_before, samples_before = len(handled_reads), len(samples(frames))
        time.sleep(2.0)
        per_read = (len(samples(frames)) - samples_before) / (len(handled_reads) - reads_before)
        assert per_read > 3.0, f"{per_read:.2f} samples per read at 250 Hz in 20 ms batches"
        with lvdt_plant.lock:  # the board's last sample, then silence
            lvdt_plant.physics = lambda board, t_s, dt_s: None
            lvdt_plant.board.emit(plant_time[0] + 0.004, 77 * LvdtBoard.meters_per_count)
        assert wait_until(lambda: samples(frames)[-1].counts == 77, 1.0)
        seqs = [s.seq for s in samples(frames)]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        stats = driver.stats()
        assert stats.dropped == 0 and stats.parse_error_count == 0 and stats.clock_resets == 0
    finally:
        driver.close()


def test_sequence_gaps_are_counted_exactly(lvdt_plant: BoardPlant) -> None:
    driver, frames = collect_driver(lvdt_plant.board.port)
    try:
        assert wait_until(lambda: len(samples(frames)) > 100, 20.0)
        with lvdt_plant.lock:
            lvdt_plant.board.inject_fault("drop", count=7)
        n = len(samples(frames))
        assert wait_until(lambda: len(samples(frames)) > n + 100, 20.0)
        assert driver.stats().dropped == 7
    finally:
        driver.close()


def test_garbage_and_bad_checksums_are_counted_never_delivered(lvdt_plant: BoardPlant) -> None:
    driver, frames = collect_driver(lvdt_plant.board.port)
    try:
        assert wait_until(lambda: len(samples(frames)) > 50, 20.0)
        with lvdt_plant.lock:
            lvdt_plant.board.inject_fault("garbage", probability=0.3)
            lvdt_plant.board.inject_fault("bad_checksum", probability=0.2)
        n = len(samples(frames))
        assert wait_until(lambda: len(samples(frames)) > n + 300, 20.0)
        stats = driver.stats()
        assert stats.parse_errors["bad_checksum"] > 10
        assert stats.parse_error_count > 50
        valid = {round(1e-3 * k / LvdtBoard.meters_per_count) for k in range(7)}
        assert {s.counts for s in samples(frames)} <= valid
        assert stats.dropped > 0  # frames eaten by the faults show up as sequence gaps
    finally:
        driver.close()


def test_restart_is_detected_and_the_clock_refitted(lvdt_plant: BoardPlant) -> None:
    driver, frames = collect_driver(lvdt_plant.board.port)
    try:
        assert wait_until(lambda: len(samples(frames)) > 100, 20.0)
        with lvdt_plant.lock:
            lvdt_plant.board.inject_fault("restart")
        assert wait_until(lambda: driver.stats().restarts == 1, 20.0)
        n = len(frames)
        assert wait_until(lambda: len(frames) > n + 100, 20.0)
        stamps = [stamp for f, stamp in frames[n:] if isinstance(f, LvdtSample)]
        assert abs(stamps[-1] - time.monotonic()) < 1.0  # stamps stay on the host clock through the reset
        assert driver.stats().dropped == 0
    finally:
        driver.close()


def test_a_rebooted_board_gets_its_rate_again_and_the_reboot_is_counted(link: Path) -> None:
    """The campaign's board came back from a reset at its boot rate (500 Hz) while its node said 250 Hz."""
    lvdt_plant = BoardPlant(LvdtBoard("lvdt_base", link_path=link, sample_rate_hz=500.0), ramp)
    driver, frames = collect_driver(lvdt_plant.board.port, setup=[SetRate(250.0)])
    try:
        assert wait_until(
            lambda: len(samples(frames)) > 100 and lvdt_plant.board.sample_rate_hz == 250.0, 20.0
        )
        assert driver.stats().boots == 0 and driver.stats().commanded_rate_hz == 250.0
        with lvdt_plant.lock:
            lvdt_plant.board.inject_fault("restart")
        assert wait_until(lambda: driver.stats().boots == 1 and driver.stats().restarts == 1, 20.0)
        assert wait_until(lambda: lvdt_plant.board.sample_rate_hz == 250.0, 5.0), (
            lvdt_plant.board.sample_rate_hz
        )
        stats = driver.stats()
        assert stats.seconds_since_sample < 1.0 and stats.last_sample_stamp_s is not None
    finally:
        driver.close()
        lvdt_plant.close()


def test_the_setup_is_sent_once_per_idn_not_in_a_loop(lvdt_plant: BoardPlant) -> None:
    """The IDN answer gets the setup again, but no new IDN query: a driver that asked again on every answer
    ping-ponged IDN with the board, re-sending STOP between the cam's speed commands (the sim sweep's cam
    speed dipped by 3 % whenever a STOP and its SETSPEED fell into different plant steps)."""
    driver, frames = collect_driver(lvdt_plant.board.port, setup=[SetRate(250.0), Stop()])
    try:
        assert wait_until(lambda: len(samples(frames)) > 250, 20.0)
        time.sleep(1.0)
        with lvdt_plant.lock:
            commands = list(lvdt_plant.board.commands)
        assert sum(isinstance(c, IdentifyQuery) for c in commands) == 1
        assert sum(isinstance(c, Stop) for c in commands) <= 2  # at connect and after the IDN answer
        assert driver.stats().boots == 0
    finally:
        driver.close()


def test_keepalive_answers_are_not_samples(lvdt_plant: BoardPlant) -> None:
    driver, frames = collect_driver(lvdt_plant.board.port)
    try:
        assert wait_until(lambda: len(samples(frames)) > 50, 20.0)
        with lvdt_plant.lock:
            lvdt_plant.board.inject_fault("drop", probability=1.0)  # the board still answers PING, no sample
        assert wait_until(lambda: driver.stats().seconds_since_sample > 1.5, 20.0)
        stats = driver.stats()
        assert stats.seconds_since_data < 1.0  # the ACKs keep coming
    finally:
        driver.close()


def test_valve_keepalive_and_board_watchdog(tmp_path: Path) -> None:
    plant = BoardPlant(PressureBoard("pressure", link_path=tmp_path / "pressure", watchdog_s=0.5), ramp)
    driver, frames = collect_driver(plant.board.port, keepalive_s=0.1)
    try:
        driver.set_keepalive(SetValve(0.5))
        driver.send(SetValve(0.5))
        assert wait_until(lambda: plant.board.valve_command == 0.5, 20.0)
        time.sleep(1.2)  # keepalives hold the command well past the board's 0.5 s watchdog
        assert plant.board.valve_command == 0.5
        assert wait_until(
            lambda: any(isinstance(f, PressureSample) and f.valve_command == 0.5 for f, _ in frames), 20.0
        )
        driver.close(final=Stop())
        assert wait_until(lambda: plant.board.valve_command == 0.0, 20.0)
        # without STOP, host silence alone makes the board safe
        driver2, _ = collect_driver(plant.board.port, keepalive_s=0.1)
        driver2.set_keepalive(SetValve(-0.3))
        assert wait_until(lambda: plant.board.valve_command == -0.3, 20.0)
        driver2._stop.set()  # the host process dies: no STOP, no keepalive
        driver2._thread.join(2)
        assert wait_until(lambda: plant.board.valve_command == 0.0 and not plant.board.host_connected, 20.0)
        driver2.close()
    finally:
        driver.close()
        plant.close()


def test_a_board_under_a_long_command_stream_keeps_bounded_memory(tmp_path: Path) -> None:
    """A host sends about 100 commands a second for as long as the sim runs: the board keeps only the last
    COMMAND_HISTORY for inspection (a list of every command grew sim_plant by about 36 MB an hour)."""
    board = PressureBoard("pressure", link_path=tmp_path / "pressure")
    host = os.open(board.port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    rng = random.Random(26)
    sent: deque[float] = deque(maxlen=5)  # the last few sent (a list would be the growth measured)

    def send(n: int) -> None:
        for _ in range(n // 50):
            batch = [round(rng.uniform(-1.0, 1.0), 3) for _ in range(50)]
            os.write(host, b"".join(encode(SetValve(v)) for v in batch))
            sent.extend(batch)
            board.service()
            with contextlib.suppress(BlockingIOError):
                os.read(host, 1 << 16)  # the board's ACKs, read as a host does

    try:
        send(3 * COMMAND_HISTORY)
        tracemalloc.start()
        before = tracemalloc.take_snapshot()
        send(20 * COMMAND_HISTORY)
        grown = sum(d.size_diff for d in tracemalloc.take_snapshot().compare_to(before, "filename"))
        tracemalloc.stop()
        assert len(board.commands) == COMMAND_HISTORY
        assert [c.command for c in board.commands if isinstance(c, SetValve)][-5:] == list(sent)
        assert grown < 64 * 1024, f"{grown} bytes more after {20 * COMMAND_HISTORY} commands"
    finally:
        os.close(host)
        board.close()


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
        assert wait_until(lambda: "open" in driver.stats().last_error, 20.0)
        assert not driver.connected
    finally:
        driver.close()
