"""The pre-flight check (commissioning/preflight.py) against the simulated rig's real emulated boards on ptys,
stepped in-process faster than real time (no ROS): a healthy rig passes, and each injected fault (a board on
the wrong port, a dead LVDT, a transducer offset, a valve that does not move the pressure, a cam that does
not turn) FAILs with its part named. Plus the pure pieces: clock drift, the valve model's rise."""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from airdamper_rig.commissioning.preflight import (
    CheckSpec,
    Preflight,
    RigUnderTest,
    clock_drift_ppm,
    predicted_rise_pa,
)
from airdamper_rig.commissioning.session import BoardSession
from airdamper_rig.control.pressure_safety import SafetyLimits, ValveModel
from airdamper_rig.devices.calibration import LvdtCalibration, PressureCalibration
from airdamper_rig.devices.protocol import PressureSample
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.sensors import PressureSensorConfig
from airdamper_rig.sim.rig import SimConfig, SimRig, open_boards
from airdamper_rig.sim.stepping import SimRunConfig, SimStepper

NODES = {"cam_motor": "cam_motor", "lvdt_base": "lvdt_base", "lvdt_sprung": "lvdt_sprung",
         "pressure_controller": "pressure"}  # fmt: skip
RATES = {"cam_motor": 100.0, "lvdt_base": 250.0, "lvdt_sprung": 250.0, "pressure_controller": 100.0}
REAL_TIME_FACTOR = 4.0  # the check waits in device (plant) time: any factor the machine keeps up with


@contextlib.contextmanager
def running_rig(tmp_path: Path, config: SimConfig) -> Iterator[SimRig]:
    """The sim rig on ptys in tmp_path/devices, stepped on a thread at REAL_TIME_FACTOR."""
    rig = SimRig(config, open_boards(config, tmp_path / "devices"))
    stepper = SimStepper(rig, SimRunConfig(real_time_factor=REAL_TIME_FACTOR))
    stop = threading.Event()

    def loop() -> None:
        while not stop.is_set():
            for _ in stepper.advance(time.monotonic()):
                pass
            time.sleep(0.005)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    try:
        yield rig
    finally:
        stop.set()
        thread.join(5)
        rig.close()


def rig_under_test(tmp_path: Path, ports: dict[str, str] | None = None, **changes: object) -> RigUnderTest:
    geometry = RigGeometry()
    rig = RigUnderTest(
        ports=ports or {node: str(tmp_path / "devices" / board) for node, board in NODES.items()},
        lvdt={"lvdt_base": LvdtCalibration(), "lvdt_sprung": LvdtCalibration()},
        transducer=PressureCalibration(),
        valve=ValveModel.for_rig(geometry),
        limits=SafetyLimits(),
        rates_hz=RATES,
    )
    return replace(rig, **changes)  # type: ignore[arg-type]


class ExactClocks:
    """The sim's exact (counter, plant time) pairs of every board, every 50 ms (what /sim/board_clock
    carries), recorded on a thread."""

    def __init__(self, rig: SimRig) -> None:
        self.rig, self.pairs = rig, {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._record, daemon=True)
        self._thread.start()

    def _record(self) -> None:
        while not self._stop.wait(0.05):
            t_s = self.rig.t_s
            for port, counter in self.rig.board_counters():
                self.pairs.setdefault(port, []).append((counter, t_s))

    def of(self, port: str) -> list[tuple[int, float]]:
        return list(self.pairs.get(port, []))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)


def run_check(rig_test: RigUnderTest, clocks: ExactClocks | None = None) -> list:
    with BoardSession(rig_test.ports, rig_test.rates_hz) as session:
        pairs = clocks.of if clocks is not None else None
        return Preflight(session, rig_test, CheckSpec(timeout_s=30.0), clock_pairs=pairs).run()


def failures(results: list) -> list[tuple[str, str]]:
    return [(r.part, r.name) for r in results if r.level == "FAIL"]


def test_a_healthy_rig_passes_and_leaves_the_valve_closed_and_the_cam_stopped(tmp_path: Path) -> None:
    with running_rig(tmp_path, SimConfig(seed=2)) as rig:
        clocks = ExactClocks(rig)
        results = run_check(rig_under_test(tmp_path), clocks)
        clocks.close()
        assert failures(results) == [], "\n".join(r.line() for r in results)
        assert not [r for r in results if r.level == "WARN"], "\n".join(r.line() for r in results)
        named = {(r.part, r.name): r for r in results}
        assert {part for part, _ in named} == {"board", "lvdt", "valve", "cam", "pressure"}
        rise = named[("valve", "fill pulse")].values
        assert rise["rise_pa"] == pytest.approx(rise["predicted_pa"], rel=0.3)
        assert abs(named[("pressure", "vented")].values["offset_pa"]) < 1000.0
        for node in ("lvdt_base", "lvdt_sprung"):  # the sim's LVDT clocks drift by up to 30 ppm
            assert abs(named[("board", f"{node} clock")].values["drift_ppm"]) < 35.0
        assert rig.boards["pressure"].valve_command == 0.0  # type: ignore[attr-defined]
        assert rig.boards["cam_motor"].commanded_speed_hz == 0.0  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("fault", "expected"),
    [
        ("wrong_port", {("board", "lvdt_base"), ("board", "pressure_controller")}),
        ("dead_lvdt", {("lvdt", "lvdt_sprung")}),
        ("transducer_offset", {("pressure", "vented")}),
        # reading below the atmosphere: the observer cannot explain it either, but the zero is the fault
        ("transducer_offset_low", {("pressure", "vented")}),
        ("valve_stuck", {("valve", "fill pulse")}),
        ("motor_stall", {("cam", "speed")}),
    ],
)
def test_each_injected_fault_fails_the_check_naming_its_part(
    tmp_path: Path, fault: str, expected: set[tuple[str, str]]
) -> None:
    config = SimConfig(seed=3)
    if fault.startswith("transducer_offset"):
        offset_pa = -25e3 if fault.endswith("low") else 25e3
        config = replace(config, pressure=PressureSensorConfig(offset_pa=offset_pa))
    rig_test = rig_under_test(tmp_path)
    if fault == "wrong_port":  # two boards swapped in the ports file
        ports = dict(rig_test.ports)
        ports["lvdt_base"], ports["pressure_controller"] = ports["pressure_controller"], ports["lvdt_base"]
        rig_test = replace(rig_test, ports=ports)
    with running_rig(tmp_path, config) as rig:
        if fault == "dead_lvdt":
            rig.update_faults(lvdt_dropout="sprung")
        elif fault == "valve_stuck":
            rig.update_faults(valve_stuck=True)
        elif fault == "motor_stall":
            rig.update_faults(motor_stall=True)
        clocks = ExactClocks(rig)
        results = run_check(rig_test, clocks)
        clocks.close()
        text = "\n".join(r.line() for r in results)
        assert set(failures(results)) == expected, text
        assert rig.boards["pressure"].valve_command == 0.0, text  # type: ignore[attr-defined]
        assert rig.boards["cam_motor"].commanded_speed_hz == 0.0, text  # type: ignore[attr-defined]
    assert all(r.reason for r in results)


def test_clock_drift_from_the_lower_envelope_of_delayed_receipts() -> None:
    rng = np.random.default_rng(7)
    for drift_ppm in (-800.0, -30.0, 0.0, 45.0, 2500.0):
        device_s = np.arange(0.0, 20.0, 0.004)
        host = 1000.0 + device_s * (1.0 + drift_ppm * 1e-6) + 3e-4 + rng.exponential(1.5e-3, device_s.size)
        counter = (np.round(device_s * 1e6).astype(np.int64) + (2**32 - 5_000_000)) % 2**32  # wraps once
        ppm, std = clock_drift_ppm(list(zip(counter.tolist(), host.tolist(), strict=True)))
        assert ppm == pytest.approx(drift_ppm, abs=max(5.0, 4 * std)), (drift_ppm, ppm, std)
    assert clock_drift_ppm([(0, 0.0), (1000, 0.001)]) is None


def test_the_predicted_rise_integrates_the_applied_commands() -> None:
    valve = ValveModel.for_rig(RigGeometry())
    rate = 1000.0 * 1e-3 / 10  # 10 ms samples
    samples = [PressureSample(i, i * 10_000, 0, 1.0 if 5 <= i < 35 else 0.0) for i in range(60)]
    rise = predicted_rise_pa(valve, 101325.0, samples)
    _, fast = valve.pressure_rate_bounds_pa_s(101325.0, 1.0, (1.0, 1.0))
    assert 0.9 * fast * 0.3 < rise < fast * 0.3  # 0.3 s open; the rate falls as the tank fills
    assert rate > 0 and predicted_rise_pa(valve, 101325.0, samples[:5]) == 0.0
    assert math.isclose(predicted_rise_pa(valve, 2e5, [samples[0]]), 0.0)
