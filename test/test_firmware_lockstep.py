"""The actuating boards' firmware in lockstep with the simulated rig (no ROS): the cam image's encoder on a
shaft path the test makes, its speed loop through the plant's DC motor, and the pressure image reading the
plant's tank through the transducer and driving its valve, with its watchdog, STOP, brown-out and the
transducer's failures acting on the simulated tank. A pyserial host talks to each board as a node would."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_firmware import built

from airdamper_rig.devices.calibration import PressureCalibration
from airdamper_rig.devices.protocol import (
    Ack,
    CamSample,
    Identify,
    Ping,
    PressureSample,
    SetRate,
    SetSpeed,
    SetValve,
    Stop,
)
from airdamper_rig.devices.protocol_client import ProtocolClient
from airdamper_rig.model.plant import ANGLE, N_STATES, OMEGA
from airdamper_rig.model.sensors import PressureSensorConfig
from airdamper_rig.sim.boards import LockstepBoard, SupplyBoard
from airdamper_rig.sim.firmware_boards import (
    FirmwareCamBoard,
    FirmwarePressureBoard,
    HarnessOptions,
    open_sim_boards,
)
from airdamper_rig.sim.rig import GroundTruth, SimConfig, SimRig

pytestmark = pytest.mark.integration
COUNTS_PER_REV = 400
WATCHDOG_S = (1.0, 1.04)  # firmware/common/main.c: 1 s, checked at every 32.8 ms timer wrap
DATASHEET = PressureCalibration()  # the transducer's transfer the sim's boards have (the board sends counts)


def pressure_pa(sample: PressureSample) -> float:
    """The sample's pressure [Pa abs] through the datasheet transfer."""
    return DATASHEET.to_pa(sample.counts)


class HostRig:
    """A SimRig with some boards as firmware, a pyserial host on each, stepped as sim_plant steps it."""

    def __init__(self, tmp_path: Path, firmware: str, config: SimConfig | None = None) -> None:
        built()
        self.config = config or SimConfig(seed=4, lvdt_clock_drift_ppm=50.0)
        self.rig = SimRig(self.config, open_sim_boards(self.config, tmp_path / "devices", firmware))
        self.hosts = {n: ProtocolClient(str(tmp_path / "devices" / n)) for n in ("cam_motor", "pressure")}
        self.frames: dict[str, list] = {n: [] for n in self.hosts}
        self.truth: list[GroundTruth] = []
        self.keepalive: dict[str, object | None] = {"cam_motor": Ping(), "pressure": Ping()}

    def run(self, seconds: float) -> None:
        """``seconds`` of plant time in 10 ms steps; each live host re-sends its keepalive every 0.2 s."""
        for i in range(round(seconds / 0.01)):
            if i % 20 == 0:
                for name, command in self.keepalive.items():
                    if command is not None:
                        self.hosts[name].send(command)
            self.truth += self.rig.step(0.01)
            for name, host in self.hosts.items():
                self.frames[name] += host.read()

    def send(self, board: str, command: object) -> None:
        """A command now, kept alive from now on."""
        self.hosts[board].send(command)
        self.keepalive[board] = command

    def samples(self, board: str, kind: type) -> list:
        return [f for f in self.frames[board] if isinstance(f, kind)]

    def truth_of(self, name: str, after_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(plant times, values) of a ground-truth name (velocity for the cam speed)."""
        from airdamper_rig.contract import GROUND_TRUTH_NAMES

        rows = [t for t in self.truth if t.t_s >= after_s]
        if name == "cam_speed":
            return np.array([t.t_s for t in rows]), np.array([t.velocities[2] for t in rows])
        i = GROUND_TRUTH_NAMES.index(name)
        return np.array([t.t_s for t in rows]), np.array([t.positions[i] for t in rows])

    def close(self) -> None:
        for host in self.hosts.values():
            host.close()
        self.rig.close()


@pytest.fixture
def cam_rig(tmp_path: Path) -> Iterator[HostRig]:
    rig = HostRig(tmp_path, "cam_motor")
    yield rig
    rig.close()


@pytest.fixture
def pressure_rig(tmp_path: Path) -> Iterator[HostRig]:
    rig = HostRig(tmp_path, "pressure")
    yield rig
    rig.close()


def test_the_cam_encoder_counts_every_edge_of_a_shaft_path_and_times_them(tmp_path: Path) -> None:
    """A speed-modulated path, wrapped as the plant wraps it: the firmware counts exactly the count
    boundaries the path crosses, and at constant speed it reads the speed to 1e-3 (an edge's time is taken
    in its interrupt, a few microseconds late when a UART interrupt runs: 4e-4 of a 10 ms window; now and
    then tens of microseconds, behind the timer's compare interrupt)."""
    built()
    board = FirmwareCamBoard("cam_motor", HarnessOptions(link_path=tmp_path / "cam", seed=2, clock_ppm=-40.0))
    host = ProtocolClient(str(tmp_path / "cam"))
    try:
        assert isinstance(board, LockstepBoard) and isinstance(board, SupplyBoard)
        rng = np.random.default_rng(11)
        omega0, depth, mod_hz = float(rng.uniform(8.0, 30.0)), float(rng.uniform(0.05, 0.3)), 1.3
        theta0 = float(rng.uniform(0.0, 2 * math.pi))

        def theta(t: float) -> float:
            return (
                theta0
                + omega0 * t
                - omega0 * depth / (2 * math.pi * mod_hz) * math.cos(2 * math.pi * mod_hz * t)
            )

        def omega(t: float) -> float:
            return omega0 * (1 + depth * math.sin(2 * math.pi * mod_hz * t))

        state = np.zeros(N_STATES)
        frames: list = []
        for k in range(1, 1501):  # 3 s in 2 ms exchanges, modulated
            t = 0.002 * k
            if k % 100 == 0:
                host.send(SetRate(500.0) if k == 100 else Ping())  # after its boot (bytes before are lost)
            state[ANGLE], state[OMEGA] = math.fmod(theta(t), 2 * math.pi), omega(t)
            board.exchange(t, state)
            frames += host.read()
        per_count = 2 * math.pi / COUNTS_PER_REV
        counted = board.firmware.peek("encoder_count")
        assert counted == math.floor(theta(3.0) / per_count) - math.floor(theta(0.002) / per_count)
        assert board.outputs["edge_late_max_us"] < 1.0  # within an instruction of a run's end
        assert board.outputs["edges_lost"] == 0
        assert board.firmware.peek("encoder_errors") == 0
        constant: list = []
        for k in range(1501, 2001):  # 1 s at constant speed
            t = 0.002 * k
            state[ANGLE] = math.fmod(theta(3.0) + omega0 * (t - 3.0), 2 * math.pi)
            state[OMEGA] = omega0
            board.exchange(t, state)
            constant += host.read()
        speeds = [f.speed_rad_s for f in constant if isinstance(f, CamSample)][-100:]  # the last 0.2 s
        errors = np.abs(np.array(speeds) / omega0 - 1)
        assert len(speeds) == 100 and np.percentile(errors, 95) < 1e-3 and errors.max() < 5e-3
        assert abs(np.mean(speeds) / omega0 - 1) < 2e-4
        assert host.parser.error_count == 0
    finally:
        host.close()
        board.close()


def test_the_cam_speed_loop_holds_the_plant_motor_and_its_watchdog_and_stop_cut_the_bridge(
    cam_rig: HostRig,
) -> None:
    rig = cam_rig
    rig.send("cam_motor", SetSpeed(2.5))
    rig.run(4.0)
    _, w = rig.truth_of("cam_speed", after_s=3.0)
    target = 2 * math.pi * 2.5
    assert abs(np.mean(w) / target - 1) < 1e-3
    assert np.sqrt(np.mean((w / target - 1) ** 2)) < 5e-3  # (the goal, 0.2 %, is benchmarked)
    assert 0.2 < rig.rig.cam.bridge_duty < 0.6  # forward, with the reserve the lab's motor has
    speeds = [s.speed_rad_s for s in rig.samples("cam_motor", CamSample)[-50:]]
    assert np.mean(speeds) == pytest.approx(target, rel=2e-3)  # what the board reports, from its encoder
    # the host goes silent: 1 s later (device time) the bridge is off and the cam slows on the brake
    rig.keepalive["cam_motor"] = None
    t_last = rig.rig.t_s  # the last SPEED went out in the last 0.2 s
    off_at = None
    for _ in range(150):
        rig.run(0.01)
        if rig.rig.cam.bridge_duty == 0.0 and off_at is None:
            off_at = rig.rig.t_s
    assert off_at is not None and off_at - t_last < WATCHDOG_S[1]
    rig.run(1.0)
    assert rig.truth_of("cam_speed", after_s=rig.rig.t_s - 0.05)[1][-1] < 0.1 * target
    # a new setpoint starts it again; STOP cuts it at once
    rig.send("cam_motor", SetSpeed(2.5))
    rig.run(1.5)
    assert rig.rig.cam.bridge_duty > 0.1
    rig.hosts["cam_motor"].send(Stop())
    rig.keepalive["cam_motor"] = Ping()
    rig.run(0.05)
    assert rig.rig.cam.bridge_duty == 0.0
    assert Ack("STOP") in rig.frames["cam_motor"]


def test_the_pressure_firmware_reads_the_plant_tank_and_drives_its_valve(pressure_rig: HostRig) -> None:
    rig = pressure_rig
    rig.run(1.0)
    readings = rig.samples("pressure", PressureSample)[-50:]
    assert len(readings) == 50
    _, tank = rig.truth_of("tank_1_pressure", after_s=0.5)
    # the transducer's 250 Pa noise, ADC quantisation (305 Pa per 12-bit count) and transition noise
    assert np.mean([pressure_pa(r) for r in readings]) == pytest.approx(np.mean(tank), abs=300.0)
    assert all(r.valve_command == 0.0 for r in readings)
    rig.send("pressure", SetValve(0.5))
    rig.run(1.0)
    assert rig.rig.valve_opening == pytest.approx(129 / 256, abs=1e-6)  # VALVE 0.5: OCR2A 128, 129/256 high
    _, opening = rig.truth_of("valve_opening", after_s=rig.rig.t_s - 0.5)
    assert np.all(np.abs(opening - 129 / 256) < 1e-6)
    t, tank = rig.truth_of("tank_1_pressure", after_s=rig.rig.t_s - 0.5)
    assert np.polyfit(t, tank, 1)[0] > 2e3  # filling (about 8 kPa/s at half the fill valve)
    assert rig.samples("pressure", PressureSample)[-1].valve_command == 0.5
    # host killed mid-fill: the firmware's watchdog closes the valve 1 s (device time) after the last command
    rig.keepalive["pressure"] = None
    t_last = rig.rig.t_s
    rig.run(1.2)
    t, opening = rig.truth_of("valve_opening", after_s=t_last)
    closed_at = t[np.argmax(opening == 0.0)]
    assert opening[-1] == 0.0 and WATCHDOG_S[0] - 0.2 < closed_at - t_last < WATCHDOG_S[1]
    t, tank = rig.truth_of("tank_1_pressure", after_s=closed_at + 0.1)
    assert np.ptp(tank) < 1e3  # the tank no longer fills (thermal drift only)


def test_frames_a_host_left_in_the_tty_count_as_its_backlog(pressure_rig: HostRig) -> None:
    """0.5 s of pressure frames (50 at 100 Hz) fit in the tty's 4 KiB, so the pty refuses none; the host has
    still not read them, and the plant must hold on them (the harness once counted only refused bytes)."""
    rig = pressure_rig
    board = rig.rig.boards["pressure"]  # the image in its harness (the cam board here is an emulator)
    rig.run(0.5)  # read as a node would: nothing left behind
    assert board.backlog_lines <= 3
    for i in range(50):  # the host stays connected (its keepalive) but reads nothing
        if i % 20 == 0:
            rig.hosts["pressure"].send(Ping())
        rig.rig.step(0.01)
    assert 40 <= board.backlog_lines <= 60
    board.refresh()  # as a held plant asks it (no RUN, so no DONE): the harness's STATUS says the same
    assert 40 <= board.backlog_lines <= 60 and board.host_connected
    rig.run(0.05)  # reading again: caught up
    assert board.backlog_lines <= 3


def test_stop_brownout_and_a_failed_transducer_act_on_the_simulated_tank(pressure_rig: HostRig) -> None:
    rig = pressure_rig
    rig.send("pressure", SetValve(1.0))
    rig.run(0.5)
    assert rig.rig.valve_opening == 1.0
    rig.hosts["pressure"].send(Stop())  # STOP: closed at the next exchange
    rig.keepalive["pressure"] = Ping()
    rig.run(0.03)
    assert rig.rig.valve_opening == 0.0 and Ack("STOP") in rig.frames["pressure"]
    # brown-out mid-fill: the pins go to inputs at once (pull-downs: valves closed), no frames, then a boot
    rig.send("pressure", SetValve(1.0))
    rig.run(0.5)
    rig.rig.update_faults(brownout="pressure")
    t_low = rig.rig.t_s
    count = len(rig.frames["pressure"])
    rig.run(0.5)
    _, opening = rig.truth_of("valve_opening", after_s=t_low + 0.011)
    assert np.all(opening == 0.0) and len(rig.frames["pressure"]) == count
    rig.keepalive["pressure"] = Ping()  # the host only keeps the link alive now
    rig.rig.update_faults(brownout="")
    rig.run(0.5)
    boot = [f for f in rig.frames["pressure"][count:] if isinstance(f, Identify)]
    assert boot and boot[0].board == "pressure"
    assert rig.rig.valve_opening == 0.0  # it boots closed and stays closed until commanded
    # a transducer reading 0 Pa, then frozen, then silent: the readings the host gets
    for failure in ("zero", "stuck", "silent"):
        rig.rig.update_faults(pressure_sensor=failure)
        before = len(rig.samples("pressure", PressureSample))
        rig.run(1.0)
        got = rig.samples("pressure", PressureSample)[before + 5 :]
        if failure == "zero":
            assert got and max(pressure_pa(r) for r in got) < 1e3
        elif failure == "stuck":  # a frozen output still dithers by the ADC's own noise: a count or two
            assert got and np.ptp([pressure_pa(r) for r in got]) <= 4 * 305.2
        else:
            assert not got
        rig.rig.update_faults(pressure_sensor="")
    rig.run(0.5)
    assert pressure_pa(rig.samples("pressure", PressureSample)[-1]) > 1e5  # the cut line is whole again
    with pytest.raises(ValueError, match="emulated"):
        rig.rig.update_faults(brownout="lvdt_base")


def test_an_all_firmware_rig_runs_every_board_as_its_image(tmp_path: Path) -> None:
    config = SimConfig(seed=2, pressure=PressureSensorConfig(noise_rms_pa=0.0))
    rig = HostRig(tmp_path, "all", config)
    try:
        kinds = {name: type(board).__name__ for name, board in rig.rig.boards.items()}
        assert kinds == {
            "cam_motor": "FirmwareCamBoard",
            "lvdt_base": "FirmwareLvdtBoard",
            "lvdt_sprung": "FirmwareLvdtBoard",
            "pressure": "FirmwarePressureBoard",
        }
        rig.send("cam_motor", SetSpeed(2.0))
        rig.run(2.5)
        assert rig.rig.cam.bridge_duty > 0.1 and isinstance(rig.rig.valve, FirmwarePressureBoard)
        _, w = rig.truth_of("cam_speed", after_s=2.0)
        assert np.mean(w) == pytest.approx(4 * math.pi, rel=2e-3)
        # every image's counter is known exactly, as an emulator's: the pairs the host's clock mapping gets
        counters = dict(rig.rig.board_counters())
        assert set(counters) == {board.port for board in rig.rig.boards.values()}
        for board in rig.rig.boards.values():
            assert counters[board.port] == board.counter_us(rig.rig.t_s)
            assert abs(counters[board.port] - 1e6 * rig.rig.t_s) < 1e6 * 0.2  # booted within 0.2 s
    finally:
        rig.close()
