"""Host-side calibration (commissioning/calibration.py): the line and its uncertainty on synthetic points,
a mistyped reference refused in one line, the calibration file merged per node; and the whole procedure
against the simulated rig's boards (in-process, no ROS) with gain, offset and transducer errors the host
does not know: found within 0.1 % / 20 um / 1 kPa of the truth."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_commissioning_preflight import running_rig

from airdamper_rig.commissioning.calibration import (
    CalibrationError,
    Point,
    calibrate_lvdt,
    calibrate_pressure,
    checked_result,
    fit_line,
    load_document,
    merge_calibration,
    point_from_counts,
    residuals,
)
from airdamper_rig.commissioning.session import BoardSession
from airdamper_rig.model.sensors import LvdtSensor, LvdtSensorConfig, PressureSensorConfig
from airdamper_rig.sim.rig import Fixtures, SimConfig, SimRig


def synthetic_points(rng: np.random.Generator, refs: list[float], gain: float, intercept: float, sem: float):
    """Points of the line counts = (ref - intercept) / gain with Gaussian errors of ``sem`` counts."""
    return [Point(r, (r - intercept) / gain + sem * rng.standard_normal(), sem * 10, sem, 250) for r in refs]


def test_the_line_recovers_gain_and_intercept_within_its_stated_uncertainty() -> None:
    rng = np.random.default_rng(11)
    z_gain, z_intercept = [], []
    for _ in range(400):
        gain, intercept = rng.uniform(1.1e-5, 1.3e-5), rng.uniform(-1e-3, 1e-3)
        line = fit_line(synthetic_points(rng, [-5e-3, 0.0, 5e-3], gain, intercept, 0.08))
        z_gain.append((line.gain - gain) / line.gain_std)
        z_intercept.append((line.intercept - intercept) / line.intercept_std)
    # chi2/dof scaling above 1 makes the intervals a little conservative, never optimistic
    assert 0.8 < np.std(z_gain) < 1.1 and 0.8 < np.std(z_intercept) < 1.1
    assert abs(np.mean(z_gain)) < 0.15 and abs(np.mean(z_intercept)) < 0.15


def test_a_point_off_the_line_is_refused_in_one_line() -> None:
    from airdamper_rig.commissioning.calibration import CalibrationResult

    rng = np.random.default_rng(3)
    good = synthetic_points(rng, [-5e-3, 0.0, 5e-3], 1.2e-5, 2e-4, 0.08)
    check = synthetic_points(rng, [2.5e-3], 1.2e-5, 2e-4, 0.08)[0]
    typo = replace(check, reference=2.0e-3)  # the user typed 2.0 for the 2.5 mm block
    line = fit_line(good)
    ok = CalibrationResult("lvdt_base", "lvdt", line, residuals(line, good, [check], 5e-5), "d", "b", "p")
    assert checked_result(ok) is ok and ok.checked
    bad = CalibrationResult("lvdt_base", "lvdt", line, residuals(line, good, [typo], 5e-5), "d", "b", "p")
    with pytest.raises(CalibrationError) as caught:
        checked_result(bad)
    message = str(caught.value)
    assert "\n" not in message and message.startswith("lvdt_base: the point at 2 mm is 0.49")
    assert "Nothing written" in message
    with pytest.raises(CalibrationError, match="two distinct reference points"):
        fit_line(good[:1] * 2)


def test_batch_means_make_a_correlated_points_error_honest() -> None:
    rng = np.random.default_rng(5)
    errors, sems = [], []
    for _ in range(300):  # band-limited noise: each sample correlates with its neighbours (AR(1), 0.9)
        noise = np.zeros(250)
        for i in range(1, 250):
            noise[i] = 0.9 * noise[i - 1] + math.sqrt(1 - 0.81) * rng.standard_normal()
        point = point_from_counts(0.0, list(np.round(100.0 + 3.0 * noise).astype(int)))
        errors.append(point.counts_mean - 100.0)
        sems.append(point.counts_sem)
    assert np.std(errors) == pytest.approx(np.mean(sems), rel=0.3)  # a naive std/sqrt(n) is 3x too small


def test_the_calibration_file_keeps_the_other_nodes_and_refuses_a_damaged_one(tmp_path: Path) -> None:
    from airdamper_rig.commissioning.calibration import CalibrationResult

    rng = np.random.default_rng(1)
    points = synthetic_points(rng, [-5e-3, 0.0, 5e-3], 1.2e-5, 0.0, 0.08)
    line = fit_line(points)
    result = CalibrationResult(
        "lvdt_sprung", "lvdt", line, residuals(line, points, [], 5e-5), "2026-01-01T00:00:00Z",
        "lvdt,lvdt,avr-1.0", "/dev/ttyUSB2",
    )  # fmt: skip
    existing = {"lvdt_base": {"ros__parameters": {"offset_m": 1e-4}}}
    merged = merge_calibration(existing, result)
    assert merged["lvdt_base"] == existing["lvdt_base"]
    section = merged["lvdt_sprung"]["ros__parameters"]
    assert section["meters_per_count"] == line.gain and section["calibration"]["board"] == "lvdt,lvdt,avr-1.0"
    assert len(section["calibration"]["reference_m"]) == 3
    text = yaml.safe_dump(merged)
    assert yaml.safe_load(text) == merged
    with pytest.raises(CalibrationError, match="not a params file"):
        load_document("- just\n- a list\n", "cal.yaml", yaml.safe_load)


class FixtureOperator:
    """The lab's hands on the in-process sim rig: gauge blocks and a pressure calibrator are its fixtures."""

    def __init__(self, rig: SimRig, typed: dict[float, float] | None = None) -> None:
        self.rig, self.typed = rig, typed or {}
        self.lines: list[str] = []

    def say(self, text: str) -> None:
        self.lines.append(text)

    def set_lvdt(self, node: str, position_m: float) -> float:
        self.rig.set_fixtures(
            replace(self.rig.fixtures, **{f"{node}_clamped": True, f"{node}_m": position_m})
        )
        return self.typed.get(position_m, position_m)

    def release_lvdt(self, node: str) -> None:
        self.rig.set_fixtures(replace(self.rig.fixtures, **{f"{node}_clamped": False}))

    def vent_to_atmosphere(self, barometer_pa: float) -> float:
        return barometer_pa

    def set_reference_pressure(self, pressure_pa: float) -> float:
        self.rig.set_fixtures(
            replace(self.rig.fixtures, pressure_reference=True, pressure_reference_pa=pressure_pa)
        )
        return pressure_pa

    def release_reference(self) -> None:
        self.rig.set_fixtures(Fixtures())


def local_lvdt_slope(config: LvdtSensorConfig, at_m: float = 0.0) -> float:
    """The true LVDT's output per metre of core travel at ``at_m``: its gain and the nonlinearity's slope
    there (the sim's sensor model, noise off, as the world the calibration measures)."""
    quiet = replace(config, noise_rms_m=0.0, bandwidth_hz=0.0)
    sensor = LvdtSensor(quiet, np.random.default_rng(0))
    h = 1e-4
    return (sensor.measure(1.0, at_m + h) - sensor.measure(2.0, at_m - h)) / (2 * h)


def test_the_procedures_find_the_sims_hidden_gain_offset_and_transducer_zero(tmp_path: Path) -> None:
    lsb = 50e-3 / 4096
    base = LvdtSensorConfig(gain=1.034, offset_m=0.61e-3)
    sprung = LvdtSensorConfig(gain=0.968, offset_m=-0.43e-3)
    config = SimConfig(
        seed=8, lvdt_base=base, lvdt_sprung=sprung, pressure=PressureSensorConfig(offset_pa=-27e3)
    )
    ports = {"lvdt_base": "lvdt_base", "lvdt_sprung": "lvdt_sprung", "pressure_controller": "pressure"}
    with running_rig(tmp_path, config) as rig:
        operator = FixtureOperator(rig)
        links = {node: str(tmp_path / "devices" / board) for node, board in ports.items()}
        rates = {"lvdt_base": 250.0, "lvdt_sprung": 250.0, "pressure_controller": 100.0}
        with BoardSession(links, rates) as session:
            for node, sensor in (("lvdt_base", base), ("lvdt_sprung", sprung)):
                result = calibrate_lvdt(session, node, operator, [-5e-3, 0.0, 5e-3], [2.5e-3], date="d")
                slope = local_lvdt_slope(sensor)
                true_mpc, true_offset = lsb / slope, -sensor.offset_m / slope
                assert result.line.gain == pytest.approx(true_mpc, rel=1e-3), node
                assert result.line.intercept == pytest.approx(true_offset, abs=20e-6), node
                assert result.line.gain_std / result.line.gain < 3e-4 and result.checked
            pressure = calibrate_pressure(session, operator, 101325.0, [300e3, 500e3], date="d")
            zero = -pressure.line.intercept
            # the transducer reads p - 27 kPa through the datasheet transfer: zero 125 kPa - 27 kPa
            assert zero == pytest.approx(125e3 - 27e3, abs=1000.0)
            assert pressure.line.gain == pytest.approx(5.0 / 4096 * 250e3, rel=2e-3)
            assert rig.boards["pressure"].valve_command == 0.0  # type: ignore[attr-defined]
            assert not rig.fixtures.lvdt_base_clamped and not rig.fixtures.pressure_reference
            mistyped = FixtureOperator(rig, typed={2.5e-3: 3.0e-3})
            with pytest.raises(CalibrationError, match=r"lvdt_base: the point at 3 mm is 0\.[45]"):
                calibrate_lvdt(session, "lvdt_base", mistyped, [-5e-3, 0.0, 5e-3], [2.5e-3], date="d")


def test_a_stale_or_foreign_calibration_is_a_problem_the_defaults_are_not() -> None:
    from airdamper_rig.devices.calibration import CalibrationRecord, parse_utc

    now = parse_utc("2026-06-01T00:00:00Z")
    assert now is not None
    record = CalibrationRecord("2026-05-01T12:00:00Z", "lvdt,lvdt_base,avr-1.0", "/dev/serial/by-id/a", 90.0)
    assert record.problem("lvdt,lvdt_base,avr-1.0", "/dev/serial/by-id/a", now) == ""
    assert record.problem("", "/dev/serial/by-id/a", now) == ""  # the board has not answered yet
    old = replace(record, max_age_days=20.0).problem("lvdt,lvdt_base,avr-1.0", "/dev/serial/by-id/a", now)
    assert old.startswith("calibration of 2026-05-01 is 30 days old (more than calibration_max_age_days = 20")
    other = record.problem("lvdt,lvdt_sprung,avr-1.0", "/dev/serial/by-id/a", now)
    assert other.startswith(
        "calibration made for board lvdt,lvdt_base,avr-1.0, this port has lvdt,lvdt_sprung"
    )
    assert record.problem("lvdt,lvdt_base,avr-1.0", "/dev/ttyUSB0", now).startswith("calibration made on")
    assert CalibrationRecord().problem("anything", "/dev/x", now) == ""
    assert "not a UTC ISO 8601" in replace(record, date="last Tuesday").problem("", "", now)
