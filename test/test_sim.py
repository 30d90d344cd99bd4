"""The simulated rig loop (no ROS): plant + sensors + the real board emulators on ptys, read with pyserial."""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import serial
from conftest import wait_until
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from airdamper_rig.contract import GROUND_TRUTH_NAMES
from airdamper_rig.devices.emulators import FAULTS
from airdamper_rig.devices.protocol import (
    Ack,
    CamSample,
    IdentifyQuery,
    LineParser,
    LvdtSample,
    Ping,
    PressureSample,
    SetRate,
    SetSpeed,
    SetValve,
    Stop,
    encode,
)
from airdamper_rig.model.plant import INTEGRATORS, MODELS, OMEGA, PC1, PT2, TT1, TT2, PlantConfig
from airdamper_rig.model.sensors import PRESSURE_FAILURES, LvdtSensorConfig
from airdamper_rig.sim.pacing import Pacer
from airdamper_rig.sim.rig import (
    BOARD_NAMES,
    LVDT_DROPOUTS,
    Faults,
    Fixtures,
    SimConfig,
    SimRig,
    open_boards,
)
from airdamper_rig.sim.schedule import Schedule


class Host:
    """A pyserial client of one board: write commands, read every frame. Like BoardDriver, it keeps its
    last setpoint (SPEED, VALVE) alive: :func:`run` re-sends it every chunk, so the board's 1 s watchdog (on
    the wall clock) never sees a silent host however slowly a loaded machine runs the plant."""

    def __init__(self, port: str) -> None:
        self.serial = serial.serial_for_url(port, timeout=0)
        self.parser = LineParser("device")
        self.setpoint: SetSpeed | SetValve | None = None

    def send(self, command: object) -> None:
        if isinstance(command, SetSpeed | SetValve):
            self.setpoint = command
        self.serial.write(encode(command))

    def keep_alive(self) -> None:
        if self.setpoint is not None:
            self.serial.write(encode(self.setpoint))

    def read(self) -> list[object]:
        frames: list[object] = []
        while data := self.serial.read(65536):
            frames += self.parser.feed(data)
        return frames

    def close(self) -> None:
        self.serial.close()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[SimRig]:
    config = SimConfig(seed=3)
    sim = SimRig(config, open_boards(config, tmp_path / "devices"))
    yield sim
    sim.close()


def host(tmp_path: Path, board: str) -> Host:
    return Host(str(tmp_path / "devices" / board))


def run(rig: SimRig, seconds: float, hosts: list[Host], chunk_s: float = 0.01) -> list[object]:
    """Advance in chunks, reading the hosts as a live driver would; returns (truths, frames per host)."""
    truths, frames = [], [[] for _ in hosts]
    for _ in range(round(seconds / chunk_s)):
        for h in hosts:
            h.keep_alive()
        truths += rig.step(chunk_s)
        for h, f in zip(hosts, frames, strict=True):
            f += h.read()
    rig.service()  # writes the frames still waiting for their board's write (stream_write_period_s)
    for h, f in zip(hosts, frames, strict=True):
        f += h.parser.feed(drain(h.serial, 0.05))  # the pty delivers the last bytes asynchronously
    return truths, frames


def pressure_pa(sample: PressureSample) -> float:
    """The datasheet transfer of the sim's transducer: 0.5-4.5 V for 0-10 bar abs on a 5 V 12-bit ADC."""
    return sample.counts * 5.0 / 4096 * 250e3 - 125e3


def samples(frames: list[object], kind: type) -> list:
    return [f for f in frames if isinstance(f, kind)]


class RecordingLockstepCam:
    """A cam board in lockstep made for this test: it records what the rig gives it and, at every
    exchange, drives the H-bridge with a duty of its own schedule."""

    name, port, buffer_output = "cam_motor", "", False
    backlog_lines, host_connected, commanded_speed_hz = 0, False, 0.0
    sample_rate_hz = 250.0
    lockstep_period_s = 0.003

    def __init__(self) -> None:
        self.bridge_duty: float | None = None
        self.emitted: list[float] = []
        self.exchanges: list[tuple[float, float, int]] = []  # (t, the plant's cam speed, samples emitted)

    def emit(self, t_s: float, angle_rad: float, speed_rad_s: float) -> None:
        assert 0.0 <= angle_rad < 2 * math.pi
        self.emitted.append(t_s)

    def exchange(self, t_s: float, state: np.ndarray) -> None:
        self.exchanges.append((t_s, float(state[OMEGA]), len(self.emitted)))
        self.bridge_duty = 0.5 if len(self.exchanges) % 2 else 0.0

    def service(self) -> None: ...
    def refresh(self) -> None: ...
    def flush(self) -> None: ...
    def inject_fault(self, fault: str, **options: float) -> None: ...
    def clear_faults(self) -> None: ...
    def close(self) -> None: ...


def test_a_lockstep_board_runs_at_every_multiple_of_its_period_after_its_samples(tmp_path: Path) -> None:
    config = SimConfig(seed=1)
    boards = open_boards(config, tmp_path / "devices")
    boards["cam_motor"].close()
    cam = RecordingLockstepCam()
    boards["cam_motor"] = cam
    sim = SimRig(config, boards)
    try:
        for _ in range(10):
            sim.step(0.01)  # 100 ms in 10 ms steps
        times = [t for t, _, _ in cam.exchanges]
        expected = sorted(
            {round(0.003 * k, 9) for k in range(1, 34)} | {round(0.01 * k, 9) for k in range(1, 11)}
        )
        assert times == pytest.approx(expected, abs=1e-12)  # every 3 ms, and at each step's end
        for t, _, emitted in cam.exchanges:  # every sample up to the exchange came before it, none after
            assert all(e <= t + 1e-12 for e in cam.emitted[:emitted])
            assert all(e > t + 1e-12 for e in cam.emitted[emitted:])
        assert cam.emitted == pytest.approx([0.004 * k for k in range(26)], abs=1e-12)
        # the duty set at an exchange drives the motor until the next: on half the pieces the bridge brakes
        speeds = [w for _, w, _ in cam.exchanges]
        assert speeds[1] > speeds[0] >= 0.0 and max(speeds) > 0.1
        assert sim.cam.bridge_duty in (0.0, 0.5)
        with pytest.raises(ValueError, match="emulated"):
            sim.update_faults(brownout="pressure")  # an emulated board has no brown-out detector
        with pytest.raises(ValueError, match="unknown board"):
            Faults(brownout="valve")
    finally:
        sim.close()


def test_links_exist_and_vanish_on_close(tmp_path: Path) -> None:
    config = SimConfig()
    sim = SimRig(config, open_boards(config, tmp_path / "devices"))
    assert sorted(p.name for p in (tmp_path / "devices").iterdir()) == sorted(BOARD_NAMES)
    sim.close()
    assert list((tmp_path / "devices").iterdir()) == []


def test_anonymous_ports_are_shuffled_by_the_seed_and_unnamed_boards_name_their_kind(tmp_path: Path) -> None:
    kinds = {"cam_motor": "cam_motor", "lvdt_base": "lvdt", "lvdt_sprung": "lvdt", "pressure": "pressure"}
    orders = set()
    for seed in range(6):
        config = SimConfig(seed=seed, anonymous_ports=True, named_boards=False)
        devices = tmp_path / f"devices{seed}"
        sim = SimRig(config, open_boards(config, devices))
        try:
            links = sorted(p.name for p in devices.iterdir())
            assert links == ["ttyUSB0", "ttyUSB1", "ttyUSB2", "ttyUSB3"]
            kind_order = []
            for link in links:
                h = Host(str(devices / link))
                h.send(IdentifyQuery())
                sim.service()
                idn = [f for f in h.parser.feed(drain(h.serial, 0.2)) if type(f).__name__ == "Identify"]
                h.close()
                assert len(idn) == 1 and idn[0].name == idn[0].board  # no EEPROM name: the kind
                kind_order.append(idn[0].board)
            assert len({os.readlink(devices / link) for link in links}) == 4  # four distinct ptys
            assert sorted(kind_order) == sorted(kinds.values())
            orders.add(tuple(kind_order))
        finally:
            sim.close()
    assert len(orders) > 1  # the order differs between seeds


def test_fixtures_clamp_an_lvdt_core_and_put_the_transducer_on_a_reference(tmp_path: Path) -> None:
    gain, offset = 1.031, -0.4e-3  # the sensor's own errors still apply to a clamped core
    sensor = LvdtSensorConfig(noise_rms_m=0.0, nonlinearity_fs=0.0, gain=gain, offset_m=offset)
    config = SimConfig(seed=1, lvdt_sprung=sensor)
    sim = SimRig(config, open_boards(config, tmp_path / "devices"))
    try:
        sprung, pressure = host(tmp_path, "lvdt_sprung"), host(tmp_path, "pressure")
        sim.set_fixtures(
            Fixtures(lvdt_sprung_clamped=True, lvdt_sprung_m=12e-3, pressure_reference=True,
                     pressure_reference_pa=350e3)
        )  # fmt: skip
        _, (fs, fp) = run(sim, 0.5, [sprung, pressure])
        counts = [s.counts for s in samples(fs, LvdtSample)[-50:]]
        assert set(counts) == {round((gain * 12e-3 + offset) / (50e-3 / 4096))}
        readings = [pressure_pa(s) for s in samples(fp, PressureSample)[-30:]]
        assert np.mean(readings) == pytest.approx(350e3, abs=200)  # 305 Pa counts, 250 Pa noise
        sim.set_fixtures(Fixtures())
        _, (fs, _) = run(sim, 0.5, [sprung, pressure])
        assert abs(samples(fs, LvdtSample)[-1].counts) < 50  # back on the resting mass
    finally:
        sim.close()


def test_lvdt_frames_follow_the_plant(rig: SimRig, tmp_path: Path) -> None:
    base, sprung, cam = (
        host(tmp_path, "lvdt_base"),
        host(tmp_path, "lvdt_sprung"),
        host(tmp_path, "cam_motor"),
    )
    cam.send(SetSpeed(2.0))
    truths, (fb, fs, fc) = run(rig, 4.0, [base, sprung, cam])
    lb, ls = samples(fb, LvdtSample), samples(fs, LvdtSample)
    assert len(lb) == len(ls) == 4 * 500 + 1
    assert [s.seq for s in lb[:5]] == [0, 1, 2, 3, 4]
    counts = np.array([s.counts for s in lb[-1000:]])
    lsb = 50e-3 / 4096
    # the last 2 s: cam at ~2 Hz, U = 1.5 mm -> about +/-123 counts, with LVDT noise (7 um < 1 LSB)
    assert 110 < counts.max() < 135 and -135 < counts.min() < -110
    truth_base = np.array([t.positions[0] for t in truths])
    assert np.max(np.abs(truth_base)) == pytest.approx(counts.max() * lsb, rel=0.1)
    speeds = [s.speed_rad_s for s in samples(fc, CamSample)]
    assert speeds[-1] == pytest.approx(2 * math.pi * 2.0, rel=0.01)
    assert len(truths) == 401 and len(truths[0].positions) == len(GROUND_TRUTH_NAMES)
    # each LVDT board has its own drifting clock: device time differs and advances at a different rate
    rate_b = (lb[-1].device_time_us - lb[0].device_time_us) / 4.0e6
    rate_s = (ls[-1].device_time_us - ls[0].device_time_us) / 4.0e6
    assert lb[0].device_time_us != ls[0].device_time_us
    assert rate_b != rate_s and abs(rate_b - 1) < 1e-4 and abs(rate_s - 1) < 1e-4
    for h in (base, sprung, cam):
        h.close()


def test_valve_command_fills_and_pressure_board_reports_it(rig: SimRig, tmp_path: Path) -> None:
    board = host(tmp_path, "pressure")
    board.send(SetValve(1.0))
    truths, (frames,) = run(rig, 2.0, [board])
    readings = [pressure_pa(s) for s in samples(frames, PressureSample)]
    assert readings[0] == pytest.approx(2.0e5, abs=2000)
    assert readings[-1] > 2.3e5
    assert samples(frames, PressureSample)[-1].valve_command == 1.0
    assert truths[-1].positions[GROUND_TRUTH_NAMES.index("operating_pressure")] == pytest.approx(
        readings[-1], abs=3000
    )
    board.close()


@pytest.mark.parametrize("period_s", [0.02, 0.0])
def test_stream_boards_write_once_per_period_the_pressure_board_every_step(
    tmp_path: Path, period_s: float
) -> None:
    config = SimConfig(stream_write_period_s=period_s)
    sim = SimRig(config, open_boards(config, tmp_path / "devices"))
    sprung = host(tmp_path, "lvdt_sprung")
    held = []
    for _ in range(5):
        sim.step(0.01)
        held.append({name: board.queued_lines > 0 for name, board in sim.boards.items()})
    # writes in the steps that end at 10 ms (the first), 20 and 40 ms: on the 50 Hz /clock grid
    waits = [False, False, True, False, True] if period_s else [False] * 5
    for name in ("lvdt_base", "lvdt_sprung", "cam_motor"):
        assert [h[name] for h in held] == waits, name
    assert not any(h["pressure"] for h in held)  # in the valve loop: every step
    queued = {name: board.queued_lines for name, board in sim.boards.items()}
    for board in sim.boards.values():
        board.service()  # no command pending: the held frames keep waiting for their write
    assert {name: board.queued_lines for name, board in sim.boards.items()} == queued

    sim.step(0.01)  # 60 ms: a write
    drain(sprung.serial, 0.05)
    sprung.send(SetRate(250.0))
    sim.step(0.01)  # a step whose frames wait, yet the board answers the command at once
    assert (sim.boards["lvdt_sprung"].queued_lines > 0) == bool(period_s)
    assert sim.host_backlog_lines() <= 3  # frames held for their write are no lagging host (a step's are)
    assert Ack("RATE") in sprung.parser.feed(drain(sprung.serial, 0.05))
    sprung.close()
    sim.close()


def test_no_ground_truth_while_unwanted_and_its_grid_goes_on(rig: SimRig) -> None:
    first = rig.step(0.05)
    rig.ground_truth_wanted = False
    assert rig.step(0.05) == []
    rig.ground_truth_wanted = True
    later = rig.step(0.05)
    assert [round(t.t_s * 100) for t in first + later] == [0, 1, 2, 3, 4, 5, 11, 12, 13, 14, 15]


def drain(port: serial.Serial, quiet_s: float = 0.2) -> bytes:
    """Read until nothing has arrived for ``quiet_s``."""
    data = b""
    deadline = time.monotonic() + quiet_s
    while time.monotonic() < deadline:
        if chunk := port.read(65536):
            data += chunk
            deadline = time.monotonic() + quiet_s
        else:
            time.sleep(0.01)
    return data


def lvdt_bytes(seed: int, tmp_path: Path, name: str) -> bytes:
    config = SimConfig(seed=seed)
    sim = SimRig(config, open_boards(config, tmp_path / name))
    reader = serial.serial_for_url(str(tmp_path / name / "lvdt_sprung"), timeout=0)
    sim.plant.set_cam_speed(2 * math.pi * 3.0)
    sim.boards["cam_motor"].commanded_speed_hz = 3.0
    data = b""
    for _ in range(100):
        sim.step(0.01)
        data += reader.read(65536)
    data += drain(reader)  # the pty hands bytes to the slave asynchronously: wait for the last ones
    reader.close()
    sim.close()
    return data


def test_deterministic_with_seed(tmp_path: Path) -> None:
    first, again, other = (lvdt_bytes(s, tmp_path, n) for s, n in ((7, "a"), (7, "b"), (8, "c")))
    assert len(first) > 10000
    assert first == again
    assert first != other


def test_faults(rig: SimRig, tmp_path: Path) -> None:
    base, pressure, cam = host(tmp_path, "lvdt_base"), host(tmp_path, "pressure"), host(tmp_path, "cam_motor")
    cam.send(SetSpeed(3.0))
    pressure.send(SetValve(0.5))
    run(rig, 1.0, [base, pressure, cam])
    rig.update_faults(lvdt_dropout="base", pressure_sensor="zero", motor_stall=True, valve_stuck=True)
    pressure.send(SetValve(-1.0))  # ignored: the valve is stuck half open
    p_before = rig.operating_pressure_pa()
    _, (fb, fp, fc) = run(rig, 1.0, [base, pressure, cam])
    assert samples(fb, LvdtSample) == []
    assert {s.counts for s in samples(fp, PressureSample)} == {round(0.5 / 5 * 4096)}  # 0 Pa abs: 0.5 V
    assert rig.operating_pressure_pa() > p_before
    assert abs(samples(fc, CamSample)[-1].speed_rad_s) < 0.01
    rig.set_faults(Faults(serial_garbage="lvdt_base"))
    _, (fb, _, _) = run(rig, 1.0, [base, pressure, cam])
    assert len(samples(fb, LvdtSample)) > 400
    assert base.parser.error_count > 0
    rig.set_faults(Faults())
    pressure.send(SetValve(-1.0))
    _, (_, fp, fc) = run(rig, 1.0, [base, pressure, cam])
    assert pressure_pa(samples(fp, PressureSample)[-1]) < p_before
    assert samples(fc, CamSample)[-1].speed_rad_s > 1.0
    for h in (base, pressure, cam):
        h.close()


def test_fault_values_are_validated() -> None:
    with pytest.raises(ValueError, match="lvdt_dropout"):
        Faults(lvdt_dropout="left")
    with pytest.raises(ValueError, match="unknown board"):
        Faults(serial_garbage="lvdt_base,toaster")
    with pytest.raises(ValueError, match="pressure_sensor"):
        Faults(pressure_sensor="broken")
    assert Faults(serial_garbage="all").serial_garbage == "all"


def test_backlog_counts_the_frames_left_in_the_tty_not_only_the_refused(rig: SimRig, tmp_path: Path) -> None:
    """0.24 s of LVDT frames (120 at the boards' boot rate of 500 Hz) fit in the tty's 4 KiB: none is
    refused, yet the host has not read them. Counting only refused frames let a starved controller lag its
    plant by seconds (stop 33's CI)."""
    base = host(tmp_path, "lvdt_base")
    base.send(Ping())
    rig.step(0.02)
    base.read()
    rig.service()
    assert rig.host_backlog_lines() <= 5
    for _ in range(12):
        rig.step(0.02)
    assert rig.boards["lvdt_base"].queued_lines == 0  # every frame went into the tty
    # the kernel moves written bytes to the reader's queue asynchronously (the tty's flip buffer, a kworker):
    # on a loaded machine FIONREAD read 59 of the 120 frames at once; the count must reach them all
    assert wait_until(lambda: rig.host_backlog_lines() >= 110, 5.0), rig.host_backlog_lines()
    assert rig.host_backlog_lines() <= 130
    base.read()
    rig.service()
    assert rig.host_backlog_lines() <= 5
    base.close()


def test_backlog_counts_only_for_a_connected_host(rig: SimRig, tmp_path: Path) -> None:
    base = host(tmp_path, "lvdt_base")
    for _ in range(50):
        rig.step(0.02)
    assert rig.host_backlog_lines() == 0  # nobody connected: nothing to wait for
    base.send(Ping())
    for _ in range(50):
        rig.step(0.02)
    assert rig.host_backlog_lines() > 100  # connected and not reading: the plant loop must hold
    for _ in range(20):  # a host that reads catches up: the tty, then what it refused
        base.read()
        rig.service()
    assert rig.host_backlog_lines() <= 5
    base.close()


def test_paper_model_rig_runs(tmp_path: Path) -> None:
    config = SimConfig(plant=PlantConfig(model="paper"), lvdt_base=LvdtSensorConfig(noise_rms_m=0.0))
    sim = SimRig(config, open_boards(config, None))
    sim.boards["cam_motor"].commanded_speed_hz = 2.0
    truths = []
    for _ in range(100):
        truths += sim.step(0.02)
    sprung = [t.positions[1] for t in truths]
    assert max(sprung) > 1e-4
    assert sim.boards["lvdt_base"].port.startswith("/dev/")
    sim.close()


def test_pacer_follows_wall_time_holds_and_rebases() -> None:
    pacer = Pacer(real_time_factor=10.0, max_chunk_s=1.0, max_lag_s=0.2)
    assert pacer.chunk(100.0, 0.0) == 0.0
    assert pacer.chunk(100.01, 0.0) == pytest.approx(0.1)
    assert pacer.chunk(100.02, 0.1) == pytest.approx(0.1)
    assert pacer.chunk(100.05, 0.2, hold=True) == 0.0  # held: no plant time passes ...
    assert pacer.chunk(100.06, 0.2) == pytest.approx(0.1)  # ... and none is caught up afterwards
    assert pacer.chunk(101.06, 0.3) == pytest.approx(1.0)  # 1 s behind: clamp and rebase, no burst
    assert pacer.rebases == 1
    assert pacer.chunk(101.07, 1.3) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="real_time_factor"):
        pacer.set_real_time_factor(0.0)


def test_sample_counts_follow_board_rates_and_host_rate_changes(rig: SimRig, tmp_path: Path) -> None:
    sprung = host(tmp_path, "lvdt_sprung")
    run(rig, 2.0, [sprung])
    assert rig.samples_emitted == {"cam_motor": 201, "lvdt_base": 1001, "lvdt_sprung": 1001, "pressure": 201}
    sprung.send(SetRate(1000.0))
    _, (frames,) = run(rig, 1.0, [sprung])
    assert rig.samples_emitted["lvdt_sprung"] - 1001 == pytest.approx(1000, abs=3)
    assert rig.samples_emitted["lvdt_base"] - 1001 == 500
    assert len(samples(frames, LvdtSample)) == rig.samples_emitted["lvdt_sprung"] - 1001
    sprung.close()


def test_schedule_continues_after_a_rate_change_on_the_new_grid() -> None:
    schedule = Schedule(250.0)
    assert schedule.take(0.03) == pytest.approx(np.arange(8) * 0.004)  # the last one at 28 ms
    assert schedule.set_rate(1000.0, 0.03)
    assert not schedule.set_rate(1000.0, 0.03)
    assert schedule.take(0.035) == pytest.approx(
        [0.031, 0.032, 0.033, 0.034, 0.035]
    )  # none at or before 30 ms
    schedule.set_rate(7.0, 0.0352)
    assert schedule.take(0.2) == pytest.approx([0.035 + 1 / 7])
    fresh = Schedule(100.0)
    fresh.set_rate(500.0, 0.0)  # before anything is taken the grid still starts at 0
    assert fresh.take(0.004) == pytest.approx([0.0, 0.002, 0.004])


@pytest.mark.parametrize(("first_hz", "then_hz"), [(250.0, 1000.0), (150.0, 2000.0), (1000.0, 7.0)])
def test_a_rate_change_between_samples_does_not_crash(
    rig: SimRig, tmp_path: Path, first_hz: float, then_hz: float
) -> None:
    """Issue 14: RATE 1000 on a 250 Hz LVDT (last sample 2 ms before the chunk end) crashed the plant."""
    sprung = host(tmp_path, "lvdt_sprung")
    sprung.send(SetRate(first_hz))
    run(rig, 0.03, [sprung])
    sprung.send(SetRate(then_hz))
    truths, (frames,) = run(rig, 0.5, [sprung])
    times = [t.t_s for t in truths]
    assert times == sorted(set(times))
    seqs = [s.seq for s in samples(frames, LvdtSample)]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert len(seqs) == pytest.approx(0.5 * then_hz, abs=2)
    sprung.close()


def test_a_board_restart_at_a_new_rate_does_not_crash(rig: SimRig, tmp_path: Path) -> None:
    """The restart fault puts the board back at its boot rate mid-chunk: the same path as a RATE command."""
    sprung = host(tmp_path, "lvdt_sprung")
    sprung.send(SetRate(110.0))  # the restart chunk ends 3.6 ms after its last sample; boot rate 500 Hz
    run(rig, 0.03, [sprung])
    rig.boards["lvdt_sprung"].inject_fault("restart")
    _, (frames,) = run(rig, 0.5, [sprung])
    lvdt = samples(frames, LvdtSample)
    assert lvdt[0].seq == 0
    assert [s.seq for s in lvdt] == list(range(len(lvdt)))
    periods_us = np.diff([s.device_time_us for s in lvdt[2:]])  # at the boot rate from the next chunk on
    assert np.all(np.abs(periods_us - 2000) <= 1)
    assert 0.49 * 500 <= len(lvdt) <= 0.5 * 500 + 1
    sprung.close()


class FuzzHost:
    """A host on one board's stable link that survives unplugs: it reopens the link when it is back."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.host: Host | None = None

    def _open(self) -> Host | None:
        if self.host is None and self.link.exists():
            try:
                self.host = Host(str(self.link))
            except (OSError, serial.SerialException):
                self.host = None
        return self.host

    def send(self, command: object) -> None:
        if (h := self._open()) is not None:
            try:
                h.send(command)
            except (OSError, serial.SerialException):
                self.close()

    def read(self) -> list[object]:
        if (h := self._open()) is None:
            return []
        try:
            return h.read()
        except (OSError, serial.SerialException):
            self.close()
            return []

    def close(self) -> None:
        if self.host is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                self.host.close()
            self.host = None


RATES_HZ = st.one_of(st.floats(0.1, 5000.0), st.sampled_from([0.1, 1.0, 7.0, 110.0, 250.0, 1000.0, 2000.0]))
STEPS_S = st.sampled_from([0.0, 0.0004, 0.001, 0.0025, 0.01, 0.01, 0.05, 0.2, 1.0])
SIM_FAULTS = st.builds(
    Faults,
    lvdt_dropout=st.sampled_from(LVDT_DROPOUTS),
    valve_stuck=st.booleans(),
    pressure_sensor=st.sampled_from(PRESSURE_FAILURES),
    serial_garbage=st.sampled_from(["", "all", "lvdt_base", "lvdt_sprung,pressure", "cam_motor"]),
    motor_stall=st.booleans(),
)


class SimRigFuzz(RuleBasedStateMachine):
    """Issue 14: every legal host command, rate, fault and board restart, in any order, over a plant drawn
    from sim_plant's read-only ranges (cam stroke <= 5 mm: the model has no end stops). The rig must never
    raise, the plant must stay physical, and the ground truth must tick on at its rate."""

    def __init__(self) -> None:
        super().__init__()
        self.dir = Path(tempfile.mkdtemp(prefix="simfuzz"))
        self.rig: SimRig | None = None
        self.hosts: dict[str, FuzzHost] = {}
        self.truth_t = -math.inf
        self.pressure_limit_pa = 0.0

    @initialize(
        model=st.sampled_from(MODELS),
        integrator=st.sampled_from(INTEGRATORS),
        seed=st.integers(0, 2**31 - 1),
        initial_pressure_pa=st.floats(1e4, 1e6),
        supply_pressure_pa=st.floats(1.1e5, 1e6),
        conductance=st.sampled_from([0.0, 1e-10, 1e-9, 2e-9, 1e-8, 1e-7]),
        critical_ratio=st.floats(0.0, 0.99),
        thermal_s=st.sampled_from([0.0, 1.0, 40.0, 1e4]),
        motor_s=st.sampled_from([0.001, 0.02, 0.3, 10.0]),
        stroke_m=st.sampled_from([1e-6, 1.5e-3, 5e-3]),
        boot_rates=st.tuples(st.floats(1.0, 2000.0), st.floats(1.0, 2000.0), st.floats(1.0, 2000.0)),
        truth_hz=st.sampled_from([1.0, 100.0, 2000.0]),
    )
    def start(self, model, integrator, seed, initial_pressure_pa, supply_pressure_pa, conductance,
              critical_ratio, thermal_s, motor_s, stroke_m, boot_rates, truth_hz) -> None:  # fmt: skip
        plant = PlantConfig(
            model=model,
            integrator=integrator,
            eccentricity_m=stroke_m,
            motor_time_constant_s=motor_s,
            supply_pressure_pa=supply_pressure_pa,
            fill_conductance_m3_per_s_pa=conductance,
            vent_conductance_m3_per_s_pa=conductance,
            critical_pressure_ratio=critical_ratio,
            thermal_time_constant_s=thermal_s,
        )
        config = SimConfig(
            plant=plant,
            initial_pressure_pa=initial_pressure_pa,
            seed=seed,
            lvdt_sample_rate_hz=boot_rates[0],
            cam_sample_rate_hz=boot_rates[1],
            pressure_sample_rate_hz=boot_rates[2],
            ground_truth_rate_hz=truth_hz,
        )
        self.truth_period_s = 1.0 / truth_hz
        self.rig = SimRig(config, open_boards(config, self.dir))
        self.hosts = {name: FuzzHost(self.dir / name) for name in BOARD_NAMES}
        self.pressure_limit_pa = 1.05 * max(initial_pressure_pa, supply_pressure_pa) + 5e4

    @rule(board=st.sampled_from(BOARD_NAMES), rate_hz=RATES_HZ)
    def host_sets_rate(self, board: str, rate_hz: float) -> None:
        self.hosts[board].send(SetRate(rate_hz))

    @rule(speed_hz=st.floats(0.0, 20.0))
    def host_sets_speed(self, speed_hz: float) -> None:
        self.hosts["cam_motor"].send(SetSpeed(speed_hz))

    @rule(command=st.floats(-1.0, 1.0))
    def host_sets_valve(self, command: float) -> None:
        self.hosts["pressure"].send(SetValve(command))

    @rule(board=st.sampled_from(BOARD_NAMES), command=st.sampled_from([Stop(), Ping(), IdentifyQuery()]))
    def host_sends(self, board: str, command: object) -> None:
        self.hosts[board].send(command)

    @rule(board=st.sampled_from(BOARD_NAMES))
    def host_reconnects(self, board: str) -> None:
        self.hosts[board].close()

    @rule(faults=SIM_FAULTS)
    def set_sim_faults(self, faults: Faults) -> None:
        self.rig.set_faults(faults)

    @rule(board=st.sampled_from(BOARD_NAMES), fault=st.sampled_from(FAULTS), probability=st.floats(0.0, 1.0))
    def board_fault(self, board: str, fault: str, probability: float) -> None:
        self.rig.boards[board].inject_fault(fault, probability=probability)

    @rule(board=st.sampled_from(BOARD_NAMES))
    def board_faults_cleared(self, board: str) -> None:
        self.rig.boards[board].clear_faults()

    @rule(dt_s=STEPS_S)
    def step(self, dt_s: float) -> None:
        before = self.rig.t_s
        truths = self.rig.step(dt_s)
        for h in self.hosts.values():
            h.read()
        assert self.rig.t_s == pytest.approx(before + round(dt_s / 1e-3) * 1e-3, abs=1e-9)
        times = [t.t_s for t in truths]
        assert all(b > a for a, b in itertools.pairwise([self.truth_t, *times]))
        assert all(before < t <= self.rig.t_s + 1e-12 or t == 0.0 for t in times)
        if times:
            if self.truth_t > -math.inf:
                assert times[0] - self.truth_t == pytest.approx(self.truth_period_s, rel=1e-6)
            self.truth_t = times[-1]
        assert all(math.isfinite(v) for t in truths for v in (*t.positions, *t.velocities))

    @invariant()
    def plant_stays_physical(self) -> None:
        if self.rig is None:
            return
        state = self.rig.state
        assert np.all(np.isfinite(state))
        assert np.all(state[PC1 : PT2 + 1] > 0.0) and np.all(state[PC1 : PT2 + 1] < self.pressure_limit_pa)
        assert np.all(state[TT1 : TT2 + 1] > 0.0)

    def teardown(self) -> None:
        for h in self.hosts.values():
            h.close()
        if self.rig is not None:
            self.rig.close()
        shutil.rmtree(self.dir, ignore_errors=True)


SimRigFuzz.TestCase.settings = settings(
    max_examples=100, stateful_step_count=80, deadline=None, derandomize=True, print_blob=True
)
test_sim_rig_survives_every_legal_command_fault_and_restart = SimRigFuzz.TestCase


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_sim_rig_seeded_fuzz_campaign(seed: int) -> None:
    """The same machine driven by a seeded random walk: longer runs (400 actions) than hypothesis explores,
    uniform over the ranges instead of hypothesis' preference for edge values."""
    rng = np.random.default_rng(seed)
    machine = SimRigFuzz()

    def pick(values: tuple | list) -> object:
        return values[int(rng.integers(len(values)))]

    machine.start(
        model=pick(MODELS),
        integrator="dopri5" if seed != 3 else "lsoda",
        seed=seed,
        initial_pressure_pa=float(rng.uniform(1e4, 1e6)),
        supply_pressure_pa=float(rng.uniform(1.1e5, 1e6)),
        conductance=float(10 ** rng.uniform(-10, -7)),
        critical_ratio=float(rng.uniform(0.0, 0.99)),
        thermal_s=pick([0.0, 40.0]),
        motor_s=float(10 ** rng.uniform(-3, 1)),
        stroke_m=float(rng.uniform(1e-6, 5e-3)),
        boot_rates=tuple(float(r) for r in rng.uniform(1.0, 2000.0, 3)),
        truth_hz=float(rng.uniform(1.0, 2000.0)),
    )
    board = lambda: pick(BOARD_NAMES)  # noqa: E731
    actions = [
        lambda: machine.host_sets_rate(board(), float(10 ** rng.uniform(-1, math.log10(5000.0)))),
        lambda: machine.host_sets_speed(float(rng.uniform(0.0, 20.0))),
        lambda: machine.host_sets_valve(float(rng.uniform(-1.0, 1.0))),
        lambda: machine.host_sends(board(), pick([Stop(), Ping(), IdentifyQuery()])),
        lambda: machine.host_reconnects(board()),
        lambda: machine.set_sim_faults(
            Faults(
                lvdt_dropout=pick(LVDT_DROPOUTS),
                valve_stuck=bool(rng.integers(2)),
                pressure_sensor=pick(PRESSURE_FAILURES),
                serial_garbage=pick(["", "all", "lvdt_base", "lvdt_sprung,pressure"]),
                motor_stall=bool(rng.integers(2)),
            )
        ),
        lambda: machine.board_fault(board(), pick(FAULTS), float(rng.uniform(0.0, 1.0))),
        lambda: machine.board_faults_cleared(board()),
    ]
    try:
        for _ in range(400):
            if rng.uniform() < 0.5:
                machine.step(float(pick([0.0004, 0.001, 0.0025, 0.01, 0.01, 0.01, 0.05, 0.2, 1.0])))
            else:
                pick(actions)()
            machine.plant_stays_physical()
    finally:
        machine.teardown()
