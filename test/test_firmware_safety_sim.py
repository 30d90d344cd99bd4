"""Pressure safety on the all-firmware rig, as real processes: sim_plant with every board its AVR image in
lockstep (`firmware_boards: all`) and pressure_controller over DDS on sim time. The transducer fails mid-fill
(reads 0 Pa, then freezes: its frozen voltage still dithers by the ADC's own noise); and the host is killed
in a fill near the limit: the firmware's watchdog closes the valve. The true tank comes from
/sim/ground_truth; the transducer is never trusted by the test."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from conftest import wait_until
from test_firmware import built
from test_safety_sim import ALLOWED_PA, ERROR_WITHIN_S, SafetyRig, stamp_s

from airdamper_rig.model.damper import zeta_a_at_pressure
from airdamper_rig.model.geometry import RigGeometry

pytestmark = [pytest.mark.integration, pytest.mark.slow]
WATCHDOG_S = 1.04  # firmware/common/main.c: 1 s without a command, checked at every 32.8 ms timer wrap
PROBE_CLOCK_LAG_S = 0.1  # the kill's sim time is the test's newest /clock, which trails the plant's by up to
# this on a loaded machine; the watchdog's own 1.0-1.04 s is checked exactly in test_firmware_lockstep.py


def valve_opening(msg) -> float:
    return msg.position[list(msg.name).index("valve_opening")]


def test_on_firmware_boards_a_failed_transducer_never_over_pressurises_the_tank(
    processes, ros_probe, tmp_path: Path
) -> None:
    built()
    rig = SafetyRig(processes, ros_probe, tmp_path, "firmware_boards: all\nreal_time_factor: 2.0")
    assert "(FirmwarePressureBoard)" in processes.log("sim_plant")

    # reads 0 Pa mid-fill (towards 2.98 bar from 2.0 bar): the plausibility check, the valve closed
    assert wait_until(lambda: rig.operating_pa() > 2.3e5, 120.0), rig.operating_pa()
    t_fail = rig.now_s()
    rig.set(rig.sim_params, "fault_pressure_sensor", "zero")
    assert wait_until(lambda: rig.now_s() > t_fail + 6.0, 60.0)
    # the board averages its ADC over a frame: a frame that straddles the failure reads between the tank
    # and 0 Pa, and the set-membership observer may latch on it one frame before the plausibility check
    latency = {"zero": rig.first_error_after(t_fail, "pressure fault")}
    assert latency["zero"] <= ERROR_WITHIN_S, rig.controller_status()[-1:]
    assert rig.peak_tank_after(t_fail) <= ALLOWED_PA
    assert valve_opening(rig.truth[-1]) == 0.0  # the firmware's PWM is off
    rig.set(rig.sim_params, "fault_pressure_sensor", "")
    t_repaired = rig.now_s()
    assert wait_until(lambda: rig.repaired(t_repaired), 60.0), rig.controller_status()[-1:]
    assert rig.reset_fault().success

    # frozen as a fast fill starts: the frozen voltage reads a count or two apart, so no reading repeats for
    # long; the set-membership observer sees the valve fill a tank whose reading does not follow. (At rest a
    # frozen reading that dithers as a healthy one does cannot be told: the fill must still run when it
    # freezes. A valve-limited fill of 0.8 bar towards the limit, its openings capped, lasts about 1.5 s.)
    assert wait_until(lambda: rig.controller_level() == 0, 30.0), rig.controller_status()[-1:]
    rig.set(rig.controller_params, "target_zeta_a", float(zeta_a_at_pressure(RigGeometry(), 3.8e5)))
    assert wait_until(lambda: valve_opening(rig.truth[-1]) > 0.3, 60.0), rig.controller_status()[-1:]
    t_fail = rig.now_s()
    rig.set(rig.sim_params, "fault_pressure_sensor", "stuck")
    assert wait_until(lambda: rig.now_s() > t_fail + 8.0, 60.0)
    latency["stuck"] = rig.first_error_after(t_fail, "")
    assert latency["stuck"] <= ERROR_WITHIN_S, rig.controller_status()[-1:]
    assert rig.peak_tank_after(t_fail) <= ALLOWED_PA
    rig.set(rig.sim_params, "fault_pressure_sensor", "")
    t_repaired = rig.now_s()
    assert wait_until(lambda: rig.repaired(t_repaired), 60.0), rig.controller_status()[-1:]
    assert rig.reset_fault().success
    print(f"ERROR after [sim s]: {latency}")


def test_on_firmware_boards_a_host_killed_in_a_fill_near_the_limit_never_over_pressurises_the_tank(
    processes, ros_probe, tmp_path: Path
) -> None:
    built()
    rig = SafetyRig(processes, ros_probe, tmp_path, "firmware_boards: all\nreal_time_factor: 2.0")
    assert wait_until(lambda: rig.controller_level() == 0 and rig.operating_pa() > 2.9e5, 120.0)
    rig.set(rig.controller_params, "target_zeta_a", 0.25)  # 3.47 bar: a valve-limited fill
    assert wait_until(lambda: valve_opening(rig.truth[-1]) > 0.5, 60.0), rig.controller_status()[-1:]
    controller = next(p for name, p, _ in processes.started if name == "pressure_controller")
    t_kill = rig.now_s()
    controller.send_signal(signal.SIGKILL)
    controller.wait(10)
    assert wait_until(lambda: rig.now_s() > t_kill + 3.0, 60.0)
    closed = [stamp_s(m.header.stamp) for m in list(rig.truth) if stamp_s(m.header.stamp) >= t_kill]
    opening = [valve_opening(m) for m in list(rig.truth) if stamp_s(m.header.stamp) >= t_kill]
    t_closed = next(t for t, v in zip(closed, opening, strict=True) if v == 0.0)
    # the board's own watchdog closes the valve within 1 s of device time after the last command
    assert t_closed - t_kill < WATCHDOG_S + PROBE_CLOCK_LAG_S
    assert all(v == 0.0 for t, v in zip(closed, opening, strict=True) if t > t_closed)
    assert rig.peak_tank_after(t_kill) <= ALLOWED_PA
