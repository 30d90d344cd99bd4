"""Device-time -> host-time mapping: two boards sampling at the same instants agree to < 100 us after mapping,
through latency jitter, host stalls, clock drift, counter wrap and a device restart."""

from __future__ import annotations

import random

import numpy as np
import pytest

from airdamper_rig.devices.clock_mapping import ClockMapper
from airdamper_rig.devices.emulators import DeviceClock

RATE_HZ = 250.0


def _receipts(t: np.ndarray, rng: random.Random) -> np.ndarray:
    """Host receipt times: floor latency + exponential jitter + rare multi-ms stalls and 1 ms clock steps."""
    lat = np.array([0.3e-3 + rng.expovariate(1.0 / 1.5e-3) for _ in t])
    stalls = np.array([rng.random() < 0.002 for _ in t])
    lat[stalls] += 0.2
    host = t + lat
    return np.maximum.accumulate(host)  # a stalled reader delivers the queued samples late, in order


def _map(clock: DeviceClock, t: np.ndarray, host: np.ndarray, mapper: ClockMapper, restart_at: float = -1):
    out = np.empty_like(t)
    for i, (ti, hi) in enumerate(zip(t, host, strict=True)):
        if restart_at >= 0 and ti >= restart_at and (i == 0 or t[i - 1] < restart_at):
            clock.restart(ti)
        out[i] = mapper.map(clock.device_time_us(ti) % 2**32, hi)
    return out


@pytest.mark.parametrize("restart_at", [-1.0, 30.0])
def test_two_boards_agree_within_100_us(restart_at: float) -> None:
    rng = random.Random(1)
    t = np.arange(0.0, 60.0, 1.0 / RATE_HZ)
    clock_a = DeviceClock(offset_s=2**32 * 1e-6 - 20.0, drift_ppm=60.0)  # wraps 20 s in
    clock_b = DeviceClock(offset_s=1234.5, drift_ppm=-80.0, seed=3, jitter_us=2.0)
    map_a, map_b = ClockMapper(), ClockMapper()
    stamps_a = _map(clock_a, t, _receipts(t, rng), map_a)
    stamps_b = _map(clock_b, t, _receipts(t, rng), map_b, restart_at)
    settled = (t > 4.0) & ~((t >= restart_at) & (t < restart_at + 4.0))
    skew = np.abs(stamps_a - stamps_b)[settled]
    assert np.max(skew) < 100e-6, f"max skew {np.max(skew) * 1e6:.1f} us"
    # and both sit on the true sample instants plus the common latency floor (not on the jittered receipts)
    assert np.max(np.abs(stamps_a - t)[settled] - 0.3e-3) < 300e-6
    assert np.all(np.diff(stamps_a) > 0)  # strictly increasing, also while converging
    assert map_b.resets == (1 if restart_at > 0 else 0)
    assert map_a.resets == 0


def test_host_clock_jump_resets_the_fit() -> None:
    mapper = ClockMapper()
    clock = DeviceClock()
    t = np.arange(0.0, 10.0, 1.0 / RATE_HZ)
    for ti in t:
        mapper.map(clock.device_time_us(ti), ti + 1e-3)
    # the host clock jumps back by 100 s (sim restarted): stamps follow the new host time at once
    stamp = mapper.map(clock.device_time_us(10.0), 10.0 - 100.0 + 1e-3)
    assert mapper.resets == 1
    assert abs(stamp - (10.0 - 100.0 + 1e-3)) < 1e-6


def test_mapper_rejects_bad_configuration() -> None:
    with pytest.raises(ValueError, match="bucket_s"):
        ClockMapper(bucket_s=40.0, window_s=30.0)
