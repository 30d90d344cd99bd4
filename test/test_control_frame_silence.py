"""The pressure watchdog's silence (control/frame_silence.py): wall time on hardware, plant time on sim."""

from __future__ import annotations

import pytest

from airdamper_rig.control.frame_silence import FrameSilence

TIMEOUT_S = 0.5  # pressure_timeout_s


def test_on_hardware_the_silence_is_the_steady_clock_since_the_last_frame() -> None:
    silence = FrameSilence(sim_time=False)
    silence.frame(100.0, None)
    assert silence.silent_s(100.3, None) == pytest.approx(0.3)
    assert silence.silent_s(100.7, 5.0) == pytest.approx(0.7)  # a plant clock is not looked at
    silence.frame(100.8, None)
    assert silence.silent_s(100.9, None) == pytest.approx(0.1)


def test_on_sim_time_a_stalled_plant_is_no_silence_however_long_the_wall_clock_runs() -> None:
    silence = FrameSilence(sim_time=True)
    silence.frame(0.0, 42.0)
    for wall_s in (0.6, 1.5, 30.0):  # the plant is starved: its /clock stays at 42 s
        assert silence.silent_s(wall_s, 42.0) == 0.0


def test_on_sim_time_the_controllers_own_backlog_is_no_silence() -> None:
    """A starved controller handles frames one plant second old while the plant runs on: each handled frame
    resets the silence (judging the newest tick against the frame's stamp gave 1 s and closed the valve)."""
    silence = FrameSilence(sim_time=True)
    worst = 0.0
    for k in range(1000):  # 10 s of plant time at 100 Hz; the frames read are 1 s old
        tick_s = 1.0 + 0.01 * k
        silence.frame(0.012 * k, tick_s)  # handled now, stamped tick_s - 1 s
        worst = max(worst, silence.silent_s(0.012 * k + 0.005, tick_s + 0.01))
    assert worst == pytest.approx(0.01)


def test_on_sim_time_a_board_silent_while_the_plant_runs_is_silence_in_plant_time() -> None:
    silence = FrameSilence(sim_time=True)
    silence.frame(0.0, 10.0)
    assert silence.silent_s(0.1, 10.3) == pytest.approx(0.3)
    assert silence.silent_s(5.0, 10.3) == pytest.approx(0.3)  # the plant then stalled: still 0.3
    assert silence.silent_s(5.2, 10.6) > TIMEOUT_S


def test_on_sim_time_a_restarted_plant_counts_from_its_new_clock() -> None:
    silence = FrameSilence(sim_time=True)
    silence.frame(0.0, 300.0)  # the old run's last frame
    assert silence.silent_s(1.0, None) == 0.0  # no /clock since the reconnect: no physics runs
    assert silence.silent_s(2.0, 0.2) == 0.0  # the new plant's clock starts again from 0
    assert silence.silent_s(2.5, 0.9) == pytest.approx(0.7)  # and its board said nothing since
