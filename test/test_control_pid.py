"""PID, filter and rate limiter: closed loop on a first-order tank, anti-windup, bumpless gain changes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from airdamper_rig.control.filters import LowPassFilter, RateLimiter
from airdamper_rig.control.pid import Pid, PidGains


def tank_step(p: float, valve: float, dt: float, tau_s: float = 8.0) -> float:
    """First-order tank: fills towards 7 bar supply, vents towards 1 atm, rate proportional to the valve."""
    target = 7e5 if valve > 0 else 101325.0
    return p + abs(valve) * (target - p) * dt / tau_s


def run_loop(pid: Pid, setpoint: float, p0: float, seconds: float, dt: float = 0.01, ripple_pa: float = 0.0):
    lpf = LowPassFilter(0.3)
    p, out, meas = p0, [], []
    for i in range(int(seconds / dt)):
        measured = p + ripple_pa * math.sin(2 * math.pi * 2.5 * i * dt)
        u = pid.update(setpoint, lpf.update(measured, dt), dt)
        p = tank_step(p, u, dt)
        out.append(u)
        meas.append(p)
    return np.array(meas), np.array(out)


GAINS = PidGains(kp=1.5e-5, ki=5e-8)  # the pressure_controller defaults
STRONG_I = PidGains(kp=1e-5, ki=5e-7, kd=5e-6)  # a strong integral, to show the anti-windup


@pytest.mark.parametrize(("setpoint", "p0"), [(2e5, 1.5e5), (3e5, 1e5), (2e5, 3e5), (5e5, 1e5)])
def test_closes_the_loop_on_a_tank_with_ripple(setpoint: float, p0: float) -> None:
    p, u = run_loop(Pid(GAINS), setpoint, p0, 60.0, ripple_pa=420.0)
    t = np.arange(len(p)) * 0.01
    outside = np.abs(p - setpoint) > 0.01 * setpoint
    assert t[outside].max() < 20.0  # within 1 % after 20 s, and stays there
    assert np.all(np.abs(u) <= 1.0)


def test_anti_windup_limits_overshoot_compared_with_none() -> None:
    windup = Pid(STRONG_I, tracking_time_s=1e12)  # back-calculation effectively off
    guarded = Pid(STRONG_I)
    p_w, _ = run_loop(windup, 3e5, 1e5, 60.0)
    p_g, _ = run_loop(guarded, 3e5, 1e5, 60.0)
    assert p_w.max() > 3e5 * 1.04  # the wound-up integral overshoots
    assert p_g.max() < 3e5 * 1.01


def test_output_is_clamped_and_derivative_does_not_kick_on_setpoint_steps() -> None:
    pid = Pid(PidGains(kp=1.0, ki=0.0, kd=5.0))
    pid.update(0.0, 0.0, 0.01)
    assert pid.update(10.0, 0.0, 0.01) == 1.0
    pid2 = Pid(PidGains(kp=0.01, kd=1.0))
    pid2.update(0.0, 0.0, 0.01)
    assert pid2.update(5.0, 0.0, 0.01) == pytest.approx(0.05)  # only kp * e: no derivative of the setpoint


def test_gain_change_is_bumpless() -> None:
    pid = Pid(PidGains(kp=1e-5, ki=2e-6, kd=1e-6))
    for _ in range(100):
        pid.update(2e5, 1.9e5, 0.01)
    before = pid.output
    pid.set_gains(PidGains(kp=3e-5, ki=5e-6, kd=0.0))
    after = pid.update(2e5, 1.9e5, 0.01)
    assert after == pytest.approx(before, abs=1e-3)


def test_bad_gains_are_refused_with_the_name() -> None:
    with pytest.raises(ValueError, match="ki must be finite"):
        PidGains(kp=1.0, ki=float("nan"))


def test_low_pass_attenuates_the_ripple_and_passes_dc() -> None:
    lpf = LowPassFilter(0.3, order=2)
    dt = 0.01
    t = np.arange(0, 60, dt)
    y = np.array([lpf.update(2e5 + 420 * math.sin(2 * math.pi * 2.5 * ti), dt) for ti in t])
    tail = y[t > 30]
    assert abs(tail.mean() - 2e5) < 5
    ripple = (tail.max() - tail.min()) / 2
    assert ripple == pytest.approx(420 * lpf.gain_at(2.5), rel=0.2)
    assert ripple < 10
    with pytest.raises(ValueError, match="cutoff_hz"):
        LowPassFilter(0.0)


def test_rate_limiter_ramps() -> None:
    ramp = RateLimiter(0.5)
    values = [ramp.step(2.0, 0.1) for _ in range(50)]
    assert values[0] == pytest.approx(0.05)
    assert values[-1] == 2.0
    assert ramp.step(0.0, 1.0) == 1.5
