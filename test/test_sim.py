"""The simulated rig loop (no ROS): plant + sensors + the real board emulators on ptys, read with pyserial."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import serial

from airdamper_rig.contract import GROUND_TRUTH_NAMES
from airdamper_rig.devices.protocol import (
    CamSample,
    LineParser,
    LvdtSample,
    Ping,
    PressureSample,
    SetRate,
    SetSpeed,
    SetValve,
    encode,
)
from airdamper_rig.model.plant import PlantConfig
from airdamper_rig.model.sensors import LvdtSensorConfig
from airdamper_rig.sim.pacing import Pacer
from airdamper_rig.sim.rig import BOARD_NAMES, Faults, SimConfig, SimRig, open_boards


class Host:
    """A pyserial client of one board: write commands, read every frame."""

    def __init__(self, port: str) -> None:
        self.serial = serial.serial_for_url(port, timeout=0)
        self.parser = LineParser("device")

    def send(self, command: object) -> None:
        self.serial.write(encode(command))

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
        truths += rig.step(chunk_s)
        for h, f in zip(hosts, frames, strict=True):
            f += h.read()
    for h, f in zip(hosts, frames, strict=True):
        f += h.parser.feed(drain(h.serial, 0.05))  # the pty delivers the last bytes asynchronously
    return truths, frames


def samples(frames: list[object], kind: type) -> list:
    return [f for f in frames if isinstance(f, kind)]


def test_links_exist_and_vanish_on_close(tmp_path: Path) -> None:
    config = SimConfig()
    sim = SimRig(config, open_boards(config, tmp_path / "devices"))
    assert sorted(p.name for p in (tmp_path / "devices").iterdir()) == sorted(BOARD_NAMES)
    sim.close()
    assert list((tmp_path / "devices").iterdir()) == []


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
    readings = samples(frames, PressureSample)
    assert readings[0].pressure_pa == pytest.approx(2.0e5, abs=2000)
    assert readings[-1].pressure_pa > 2.3e5
    assert readings[-1].valve_command == 1.0
    assert truths[-1].positions[GROUND_TRUTH_NAMES.index("operating_pressure")] == pytest.approx(
        readings[-1].pressure_pa, abs=3000
    )
    board.close()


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
    assert {s.pressure_pa for s in samples(fp, PressureSample)} == {0.0}
    assert rig.operating_pressure_pa() > p_before
    assert abs(samples(fc, CamSample)[-1].speed_rad_s) < 0.01
    rig.set_faults(Faults(serial_garbage="lvdt_base"))
    _, (fb, _, _) = run(rig, 1.0, [base, pressure, cam])
    assert len(samples(fb, LvdtSample)) > 400
    assert base.parser.error_count > 0
    rig.set_faults(Faults())
    pressure.send(SetValve(-1.0))
    _, (_, fp, fc) = run(rig, 1.0, [base, pressure, cam])
    assert samples(fp, PressureSample)[-1].pressure_pa < p_before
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


def test_backlog_counts_only_for_a_connected_host(rig: SimRig, tmp_path: Path) -> None:
    base = host(tmp_path, "lvdt_base")
    for _ in range(50):
        rig.step(0.02)
    assert rig.host_backlog_lines() == 0  # nobody connected: nothing to wait for
    base.send(Ping())
    for _ in range(50):
        rig.step(0.02)
    assert rig.host_backlog_lines() > 100  # connected and not reading: the plant loop must hold
    base.read()
    rig.service()
    assert rig.host_backlog_lines() < 100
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
