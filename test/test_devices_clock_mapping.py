"""Device-time -> host-time mapping: two boards sampling at the same instants agree to < 100 us after mapping,
through latency jitter, host stalls, clock drift, counter wrap and a device restart."""

from __future__ import annotations

import random

import numpy as np
import pytest

from airdamper_rig.devices.clock_mapping import ClockMapper, DeferredClockMapper, TickClock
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


def _batched_receipts(arrivals: np.ndarray, read_batch_s: float, rng: random.Random) -> np.ndarray:
    """Receipt times under the driver's ``read_batch_s``: after each read it sleeps 0.5-1.5x that, takes
    what came, then waits for the next burst and handles all of it at that burst's receipt (wake 30 us)."""
    receipts = np.empty_like(arrivals)
    read_at = arrivals[0] + 30e-6
    i = int(np.searchsorted(arrivals, read_at, side="right"))
    receipts[:i] = read_at
    while i < len(arrivals):
        awake = read_at + read_batch_s * rng.uniform(0.5, 1.5)
        k = int(np.searchsorted(arrivals, awake, side="right"))  # the next burst comes after the sleep
        read_at = max(awake, arrivals[min(k, len(arrivals) - 1)]) + 30e-6
        j = int(np.searchsorted(arrivals, read_at, side="right"))
        receipts[i:j] = read_at
        i = j
    return receipts


def test_two_boards_read_in_batches_agree_within_400_us() -> None:
    """20 ms batches (an option, off by default) leave one fresh receipt per batch, 5x fewer
    than reading each sample, so the skew of two boards grows from about 30 us to 250-330 us (0.5 deg at
    4 Hz): the cost that keeps batching off on a rig stamped by receipt. A plain sleep-then-read, whose
    newest frame is up to a sample period old, gives a p95 above 200 us."""
    rng = random.Random(1)
    t = np.arange(0.0, 60.0, 1.0 / RATE_HZ)
    stamps = []
    for clock in (DeviceClock(offset_s=7.0, drift_ppm=60.0), DeviceClock(offset_s=1234.5, drift_ppm=-80.0)):
        arrivals = np.maximum.accumulate(t + [0.3e-3 + rng.expovariate(1.0 / 1.5e-3) for _ in t])
        stamps.append(_map(clock, t, _batched_receipts(arrivals, 0.02, rng), ClockMapper()))
    settled = t > 4.0
    skew = np.abs(stamps[0] - stamps[1])[settled]
    assert np.max(skew) < 400e-6 and np.percentile(skew, 95) < 150e-6, f"max skew {np.max(skew) * 1e6:.1f} us"
    assert np.max(np.abs(stamps[0] - t)[settled] - 0.3e-3) < 800e-6
    assert np.all(np.diff(stamps[0]) > 0)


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


# ---- sim time: a stepped clock learned from /clock ticks ---------------------------------------------------
WRITE_S = 0.01  # plant time per sim step: each step writes its frames (a /clock after every n-th step)


def _sim_graph(rng: np.random.Generator, duration_s: float, steps_per_tick: int = 1):
    """The sim plant's timing on a loaded host: step k writes the frames up to plant time k WRITE_S at wall
    time write[k] (late by up to 3 ms, sometimes 30 ms); every ``steps_per_tick``-th step then publishes its
    /clock (sometimes 20 ms later). Returns (write times, tick plant times, tick publish times)."""
    k = np.arange(1, round(duration_s / WRITE_S))
    late = rng.uniform(0.0, 3e-3, k.size) + np.where(rng.random(k.size) < 0.02, 30e-3, 0.0)
    busy = rng.exponential(0.5e-3, k.size) + np.where(rng.random(k.size) < 0.02, 20e-3, 0.0)
    ticking = k % steps_per_tick == 0
    write, publish = np.empty(k.size), np.empty(k.size)
    previous = 0.0
    for i in range(k.size):  # one thread: a step starts after the previous one has written (and published)
        write[i] = max(k[i] * WRITE_S + late[i], previous + 1e-5)
        publish[i] = previous = write[i] + (busy[i] if ticking[i] else 1e-5)
    return write, k[ticking] * WRITE_S, publish[ticking]


def _receiver(rng: np.random.Generator, graph, samples_s: np.ndarray, write_delay_s: float):
    """One board process: when each sample is read, and when each tick reaches it (5 % of ticks lost)."""
    write, tick_s, publish = graph
    step = np.ceil(samples_s / WRITE_S - 1e-9).astype(int) - 1  # the step that writes each sample
    latency = (
        50e-6 + rng.exponential(1e-3, samples_s.size) + np.where(rng.random(samples_s.size) < 0.01, 0.02, 0)
    )
    reads = np.maximum.accumulate(write[step] + write_delay_s + latency)
    arrivals = (
        publish + rng.exponential(2e-3, publish.size) + np.where(rng.random(publish.size) < 0.05, 0.05, 0)
    )
    arrivals = np.maximum.accumulate(arrivals)  # in order, as DDS delivers one writer's samples
    kept = rng.random(publish.size) > 0.05
    return reads, [(a, t, p) for a, t, p, ok in zip(arrivals, tick_s, publish, kept, strict=True) if ok]


def _replay(clock: DeviceClock, samples_s, reads, arrivals, deferred: bool) -> np.ndarray:
    """Stamps from one process: ticks and reads in time order, as the node sees them."""
    now = [0.0]
    ticks = TickClock(reference_now=lambda: now[0])
    mapper = DeferredClockMapper(ticks) if deferred else ClockMapper(quantile=0.25)
    events = sorted(
        [(a, 0, i) for i, a in enumerate(a for a, _, _ in arrivals)]
        + [(r, 1, i) for i, r in enumerate(reads)]
    )
    last_tick = None
    stamps = np.full(samples_s.size, np.nan)
    for when, kind, i in events:
        now[0] = when
        if kind == 0:
            ticks.add(arrivals[i][1], arrivals[i][2])
            last_tick = arrivals[i][1]
        elif last_tick is not None:  # deferred: the tick clock's estimate; else the last tick received
            host = ticks.now() if deferred else last_tick
            stamps[i] = mapper.map(clock.device_time_us(samples_s[i]), host)
    return stamps


@pytest.mark.parametrize("steps_per_tick", [1, 2])  # /clock at 100 Hz, at 50 Hz (the default)
def test_two_boards_on_sim_time_agree_within_10_us(steps_per_tick: int) -> None:
    rng = np.random.default_rng(7)
    samples = np.arange(1, 40 * round(RATE_HZ)) / RATE_HZ
    ticks = _sim_graph(rng, 41.0, steps_per_tick)
    clock_a = DeviceClock(offset_s=3.1, drift_ppm=27.0)
    clock_b = DeviceClock(offset_s=8.7, drift_ppm=-12.0)
    rx_a, rx_b = _receiver(rng, ticks, samples, 0.0), _receiver(rng, ticks, samples, 100e-6)
    settled = samples > 5.0
    a = _replay(clock_a, samples, *rx_a, deferred=True)
    b = _replay(clock_b, samples, *rx_b, deferred=True)
    assert np.all(np.isfinite(a[settled])) and np.all(np.diff(a[np.isfinite(a)]) > 0)
    skew = np.abs(a - b)[settled]
    assert np.max(skew) < 10e-6, f"max skew {np.max(skew) * 1e6:.1f} us"
    assert np.max(np.abs(a - samples)[settled]) < 10e-6  # and both sit on the true sample instants
    # the last tick received as the receipt time (what the node clock shows) is far off: ms, not us
    old_a = _replay(clock_a, samples, *rx_a, deferred=False)
    old_b = _replay(clock_b, samples, *rx_b, deferred=False)
    assert np.percentile(np.abs(old_a - old_b)[settled], 95) > 100e-6


def test_tick_clock_bounds_a_receipt_by_the_next_tick() -> None:
    now = [0.0]
    clock = TickClock(max_ahead_s=0.05, reference_now=lambda: now[0])
    assert clock.bound(0.0) is None and clock.now() is None
    for k in range(1, 101):  # tick k (host time k * 10 ms) published at reference 100 + k * 20 ms: half rate
        clock.add(k * 0.01, 100.0 + k * 0.02)
    assert clock.bound(100.0 + 50 * 0.02 + 1e-6) == 0.51  # the first tick published after the receipt
    assert clock.bound(100.0 + 100 * 0.02) is None  # not bounded until a later tick arrives
    assert clock.now(100.0 + 100 * 0.02 + 0.04) == pytest.approx(1.0 + 0.02)  # advances at the observed rate
    assert clock.now(100.0 + 100 * 0.02 + 10.0) == pytest.approx(1.0 + 0.05)  # a paused clock stays paused
    clock.add(0.005, 103.0)  # the sim restarted: time went back
    assert clock.resets == 1 and clock.bound(102.5) is None and clock.now(103.0) == 0.005
    with pytest.raises(ValueError, match="window_s"):
        TickClock(window_s=0.0)


def test_deferred_mapper_resets_on_a_device_restart() -> None:
    now = [0.0]
    ticks = TickClock(reference_now=lambda: now[0])
    mapper = DeferredClockMapper(ticks)
    clock = DeviceClock(offset_s=5.0)
    for j in range(1, 2500):
        t = j / RATE_HZ
        if j == 1500:
            clock.restart(t)
        now[0] = t + 1e-3
        if j % 2 == 1:
            ticks.add(t, t + 2e-3)  # published after the frames it closes were read
        stamp = mapper.map(clock.device_time_us(t), ticks.now())
    assert mapper.resets == 1
    assert abs(stamp - t) < 50e-6


def test_tick_clock_restart_forgets_the_old_source_until_a_newer_tick() -> None:
    """A reconnect may mean a restarted sim plant whose /clock began again at 0 (issue 14)."""
    clock = TickClock(reference_now=lambda: 1000.5)
    for k in range(10):
        clock.add(500.0 + 0.01 * k, 1000.0 + 0.01 * k)  # the old plant, at t = 500 s
    assert clock.now() is not None and clock.now() > 500.0
    clock.restart(1000.2)
    assert clock.now() is None and clock.bound(1000.15) is None
    clock.add(500.1, 1000.1)  # an old tick delivered late: ignored
    assert clock.now() is None
    clock.add(0.01, 1000.3)  # the new plant
    assert clock.now() == pytest.approx(0.01, abs=0.25) and clock.now() < 1.0


def _late_reader_stamps(references: bool) -> tuple[np.ndarray, np.ndarray, DeferredClockMapper]:
    """40 s of 250 Hz samples (10-ms chunks, each /clock published 0.2 ms after its frames): the reader
    beats the tick for the first 3 s, then always reads 1 ms after it, so no receipt is exact again. With
    ``references`` the clock source also gives the counter every 0.5 s, plus one pair from an older
    counter epoch (20 s off), which must be dropped."""
    now = [0.0]
    ticks = TickClock(reference_now=lambda: now[0])
    mapper = DeferredClockMapper(ticks)
    clock = DeviceClock(offset_s=4.0, drift_ppm=30.0)
    samples = np.arange(1, 40 * round(RATE_HZ)) / RATE_HZ
    stamps = np.empty(samples.size)
    ref = 1000.0  # the reference (system) clock: plant time + 1000 s
    for i, t in enumerate(samples.tolist()):
        chunk_end = np.ceil(t / WRITE_S - 1e-9) * WRITE_S
        tick_published = ref + chunk_end + 2e-4
        now[0] = tick_published - 1e-4 if t < 3.0 else tick_published + 1e-3
        for k in range(round((chunk_end - WRITE_S) / WRITE_S) - 1, round(chunk_end / WRITE_S) + 1):
            if k >= 1 and ref + k * WRITE_S + 2e-4 < now[0] + 1e-9:
                ticks.add(k * WRITE_S, ref + k * WRITE_S + 2e-4)
        if references and i % 125 == 124:  # t = 0.5 s, 1 s, ...: every 0.5 s
            mapper.add_reference(clock.counter_us(t) % (1 << 32), t)
            if i == 125 * 40 - 1:  # at 20 s
                mapper.add_reference(clock.counter_us(t + 20.0), t)  # another epoch of the counter
        host = ticks.now()  # the node drops frames until its first /clock
        stamps[i] = mapper.map(clock.device_time_us(t), host) if host is not None else np.nan
    return samples, stamps, mapper


def test_exact_board_clock_pairs_keep_the_stamps_of_a_reader_that_loses_every_race() -> None:
    samples, stamps, mapper = _late_reader_stamps(references=False)
    late = samples > 20.0
    assert np.nanmax(np.abs(stamps - samples)[late]) > 1e-3  # the envelope tilts: ms off
    samples, stamps, mapper = _late_reader_stamps(references=True)
    assert np.max(np.abs(stamps - samples)[samples > 2.0]) < 2e-6  # after the start-up, where both agree
    assert mapper.references_rejected == 1 and mapper.references_accepted == 79
