"""The LVDT firmware in lockstep with the simulated rig (no ROS): the plant's physics drives ADC0 of the real
image, its own timer and crystal decide when it samples, a pyserial host reads what it sends."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from test_firmware import built

from airdamper_rig.devices.protocol import LvdtSample, Ping, SetRate
from airdamper_rig.devices.protocol_client import ProtocolClient
from airdamper_rig.model.sensors import LvdtSensorConfig
from airdamper_rig.sim.firmware_boards import (
    FIRMWARE_PARAMETERS,
    FirmwareBoardsConfig,
    FirmwareLvdtBoard,
    conditioner_volts,
    open_sim_boards,
    parse_firmware_boards,
)
from airdamper_rig.sim.rig import SimConfig, SimRig

LSB_M = 50e-3 / 4096


def test_firmware_board_names_and_the_conditioner_scale() -> None:
    assert parse_firmware_boards("") == ()
    assert parse_firmware_boards("lvdt") == ("lvdt_base", "lvdt_sprung")
    assert parse_firmware_boards(" lvdt_sprung ,lvdt_sprung") == ("lvdt_sprung",)
    assert parse_firmware_boards("pressure,lvdt_base,cam_motor") == ("cam_motor", "lvdt_base", "pressure")
    assert parse_firmware_boards("all") == ("cam_motor", "lvdt_base", "lvdt_sprung", "pressure")
    with pytest.raises(ValueError, match="cam_motor, lvdt_base"):
        parse_firmware_boards("lvdt_base,valve")
    assert (
        conditioner_volts(0.0) == 2.5 and conditioner_volts(0.025) == 5.0 and conditioner_volts(-1.0) == 0.0
    )
    assert conditioner_volts(math.nan) == 0.0
    base = FirmwareBoardsConfig()
    assert FIRMWARE_PARAMETERS.build(base, FIRMWARE_PARAMETERS.values_of(base)) == base
    assert FIRMWARE_PARAMETERS["firmware_boards"].read_only
    with pytest.raises(ValueError, match="lvdt_base, lvdt_sprung"):
        FIRMWARE_PARAMETERS.build(base, {"firmware_boards": "pressur"})


@pytest.mark.integration
def test_lvdt_firmware_in_lockstep_samples_the_plant_on_its_own_clock(tmp_path: Path) -> None:
    built()
    ideal = LvdtSensorConfig(noise_rms_m=0.0, bandwidth_hz=0.0, nonlinearity_fs=0.0)  # the board alone
    config = SimConfig(seed=5, lvdt_base=ideal, lvdt_sprung=ideal, lvdt_clock_drift_ppm=50.0)
    rig = SimRig(config, open_sim_boards(config, tmp_path / "devices", "lvdt_base,lvdt_sprung"))
    try:
        boards = [rig.boards["lvdt_base"], rig.boards["lvdt_sprung"]]
        assert all(isinstance(b, FirmwareLvdtBoard) for b in boards)
        hosts = [ProtocolClient(str(tmp_path / "devices" / name)) for name in ("lvdt_base", "lvdt_sprung")]
        frames: list[list] = [[], []]
        rig.boards["cam_motor"].commanded_speed_hz = 2.5
        truths = []
        for i in range(500):  # 5 s of plant time in 10 ms steps, as sim_plant runs it
            if i % 20 == 0:
                for h in hosts:
                    h.send(SetRate(500.0) if i == 20 else Ping())  # after the boot (bytes before it are lost)
            truths += rig.step(0.01)
            for h, f in zip(hosts, frames, strict=True):
                f += h.read()
        for board in boards:
            board.finish()
        t_truth = np.array([t.t_s for t in truths])
        for index, (board, got) in enumerate(zip(boards, frames, strict=True)):
            samples = [f for f in got if isinstance(f, LvdtSample)][-1500:]  # the last 3 s at 500 Hz
            assert len(samples) == 1500
            assert np.all(np.diff([s.seq for s in samples]) % 65536 == 1)
            t_us = np.array([s.device_time_us for s in samples], dtype=float)
            assert np.all(np.diff(t_us) == 2000)  # exact in device time
            assert (
                board.firmware.status()["extrapolated"] == 0
            )  # every conversion fell inside the plant's grid
            assert board.firmware.peek("samples_dropped") == 0
            # device time -> plant time through the board's crystal (off by its drawn drift)
            base = board.firmware.timebase()
            t_plant = (base["timer1_start_cycle"] + 16 * t_us) / base["cycles_per_s"]
            # the exact (counter, plant time) pairs the rig publishes for the host's clock mapping
            counters = np.array([board.counter_us(t) for t in t_plant[::100]], dtype=float)
            assert np.all(np.abs(counters - t_us[::100] % 2**32) <= 1.0)
            assert (board.port, board.counter_us(rig.t_s)) in rig.board_counters()
            # a cubic spline of the truth samples: linear interpolation alone would err by ~0.3 LSB at 2.5 Hz
            truth = CubicSpline(t_truth, [t.positions[index] for t in truths])(t_plant)
            error = np.array([s.counts for s in samples]) * LSB_M - truth
            # noiseless input: AVR121 decimation of 16 10-bit conversions is dithered only by the motion, so
            # the floor is between 12-bit (0.29 LSB rms) and 10-bit quantization (4/sqrt(12) = 1.15 LSB);
            # measured 0.66. A sample instant off by 0.25 ms adds ~0.4 LSB rms at this speed.
            assert np.sqrt(np.mean(error**2)) < 0.75 * LSB_M, np.sqrt(np.mean(error**2)) / LSB_M
            assert abs(np.mean(error)) < 0.3 * LSB_M
        drifts = [b.firmware.timebase()["cycles_per_s"] / 16e6 - 1 for b in boards]
        assert drifts[0] != drifts[1] and all(abs(d) <= 50e-6 for d in drifts)
        for h in hosts:
            assert h.parser.error_count == 0
            h.close()
    finally:
        rig.close()


@pytest.mark.parametrize("verb", ["up", "sweep", "tune"])
def test_firmware_needs_sim_and_brings_its_config(verb: str, tmp_path: Path, capsys) -> None:
    import yaml

    from airdamper_rig.bringup.graph import Graph, GraphError, default_params_files
    from airdamper_rig.cli.main import main

    extra = ["--criterion", "hinf"] if verb == "tune" else []
    assert (
        main([verb, "--firmware", "--out" if verb != "up" else "--run-dir", str(tmp_path / "run"), *extra])
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--firmware" in err[0] and "--sim" in err[0], err
    files = default_params_files(sim=True, firmware=True)
    assert [f.name for f in files] == ["rig.yaml", "sim.yaml", "sim_firmware.yaml"]
    values = yaml.safe_load(files[-1].read_text())["sim_plant"]["ros__parameters"]
    assert values == {"firmware_boards": "all"}
    assert FIRMWARE_PARAMETERS.build(FirmwareBoardsConfig(), values).firmware_boards == "all"
    with pytest.raises(GraphError, match="needs sim"):
        Graph(tmp_path / "graph", sim=False, firmware=True)
