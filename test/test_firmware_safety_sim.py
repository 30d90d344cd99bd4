"""Pressure safety on the all-firmware rig, as real processes: sim_plant with every board its AVR image in
lockstep (`firmware_boards: all`) and pressure_controller over DDS on sim time. The transducer fails mid-fill
(reads 0 Pa, then freezes: its frozen voltage still dithers by the ADC's own noise), then the host is killed
mid-fill: the firmware's watchdog closes the valve. The true tank comes from /sim/ground_truth; the
transducer is never trusted by the test."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from conftest import wait_until
from test_firmware import built
from test_safety_sim import ALLOWED_PA, ERROR_WITHIN_S, SafetyRig, stamp_s

pytestmark = [pytest.mark.integration, pytest.mark.slow]
WATCHDOG_S = 1.04  # firmware/common/main.c: 1 s without a command, checked at every 32.8 ms timer wrap


def valve_opening(msg) -> float:
    return msg.position[list(msg.name).index("valve_opening")]


def test_on_firmware_boards_a_failed_transducer_or_a_killed_host_never_over_pressurise_the_tank(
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
    latency = {"zero": rig.first_error_after(t_fail, "plausible minimum")}
    assert latency["zero"] <= ERROR_WITHIN_S, rig.controller_status()[-1:]
    assert rig.peak_tank_after(t_fail) <= ALLOWED_PA
    assert valve_opening(rig.truth[-1]) == 0.0  # the firmware's PWM is off
    rig.set(rig.sim_params, "fault_pressure_sensor", "")
    assert rig.reset_fault().success

    # frozen mid-fill: the frozen voltage reads a count or two apart, so no reading repeats for long; the
    # set-membership observer sees the valve fill a tank whose reading does not follow
    assert wait_until(lambda: rig.controller_level() == 0, 30.0), rig.controller_status()[-1:]
    rig.set(rig.controller_params, "target_zeta_a", 0.25)  # 3.47 bar: a long fill
    t_start = rig.now_s()
    assert wait_until(lambda: rig.now_s() > t_start + 1.5, 60.0)
    t_fail = rig.now_s()
    rig.set(rig.sim_params, "fault_pressure_sensor", "stuck")
    assert wait_until(lambda: rig.now_s() > t_fail + 8.0, 60.0)
    latency["stuck"] = rig.first_error_after(t_fail, "")
    assert latency["stuck"] <= ERROR_WITHIN_S, rig.controller_status()[-1:]
    assert rig.peak_tank_after(t_fail) <= ALLOWED_PA
    rig.set(rig.sim_params, "fault_pressure_sensor", "")
    assert rig.reset_fault().success

    # the host is killed mid-fill: the board's own watchdog closes the valve within 1 s of device time
    assert wait_until(lambda: valve_opening(rig.truth[-1]) > 0.05, 60.0), rig.controller_status()[-1:]
    controller = next(p for name, p, _ in processes.started if name == "pressure_controller")
    t_kill = rig.now_s()
    controller.send_signal(signal.SIGKILL)
    controller.wait(10)
    assert wait_until(lambda: rig.now_s() > t_kill + 3.0, 60.0)
    closed = [stamp_s(m.header.stamp) for m in list(rig.truth) if stamp_s(m.header.stamp) >= t_kill]
    opening = [valve_opening(m) for m in list(rig.truth) if stamp_s(m.header.stamp) >= t_kill]
    t_closed = next(t for t, v in zip(closed, opening, strict=True) if v == 0.0)
    # the last command went out up to one keepalive period (0.2 s of wall time, 0.4 s here) before the kill
    assert 0.5 < t_closed - t_kill < WATCHDOG_S
    assert all(v == 0.0 for t, v in zip(closed, opening, strict=True) if t > t_closed)
    assert rig.peak_tank_after(t_kill) <= ALLOWED_PA
    print(f"ERROR after [sim s]: {latency}; valve closed {t_closed - t_kill:.3f} s after the kill")
