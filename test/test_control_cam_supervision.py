"""Cam stall detection (pure): measured speed against the commanded one, on sample stamps."""

from __future__ import annotations

import math

import pytest

from airdamper_rig.control.cam_supervision import StallLimits, StallMonitor
from airdamper_rig.control.filters import RateLimiter

RATE_HZ = 100.0  # encoder feedback


def run_motor(monitor: StallMonitor, seconds: float, target_hz: float, stall_at_s: float = math.inf) -> float:
    """A ramped command and a first-order motor (tau 0.3 s) that jams at ``stall_at_s``; returns the time
    of the first stall detection (inf if none)."""
    ramp, speed, dt = RateLimiter(0.5), 0.0, 1.0 / RATE_HZ
    for k in range(round(seconds * RATE_HZ)):
        t = k * dt
        command = ramp.step(target_hz, dt)
        speed = 0.0 if t >= stall_at_s else speed + (command - speed) * dt / 0.3
        if monitor.update(t, command, speed):
            return t
    return math.inf


@pytest.mark.parametrize("target_hz", [0.5, 2.0, 6.0])
def test_a_healthy_motor_following_the_ramp_is_never_a_stall(target_hz: float) -> None:
    monitor = StallMonitor(StallLimits())
    assert run_motor(monitor, 30.0, target_hz) == math.inf
    assert not monitor.stalled and monitor.stalls == 0


def test_a_jammed_motor_is_a_stall_after_the_timeout_and_latches_until_reset() -> None:
    monitor = StallMonitor(StallLimits(timeout_s=2.0))
    detected = run_motor(monitor, 20.0, 2.0, stall_at_s=10.0)
    assert 12.0 <= detected <= 12.1
    assert monitor.stalled and "commanded 2 Hz, measured 0 Hz" in monitor.reason
    assert not monitor.update(20.0, 2.0, 2.0)  # latched: no second detection, still stalled
    assert monitor.stalled
    monitor.reset()
    assert not monitor.stalled and monitor.stalls == 1


def test_a_stopped_motor_with_no_command_is_not_a_stall() -> None:
    monitor = StallMonitor(StallLimits())
    assert not any(monitor.update(k * 0.01, 0.0, 0.0) for k in range(1000))
    assert not any(monitor.update(k * 0.01, 0.2, 0.0) for k in range(1000))  # below min_command_hz


def test_bad_limits_are_refused_with_the_name() -> None:
    with pytest.raises(ValueError, match="min_speed_ratio"):
        StallLimits(min_speed_ratio=1.5)
    with pytest.raises(ValueError, match="timeout_s"):
        StallLimits(timeout_s=math.nan)
