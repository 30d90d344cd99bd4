"""bag/receive_stamps.py: the bag recorder's log times from DDS receive times (pure)."""

from __future__ import annotations

from airdamper_rig.bag.receive_stamps import MAX_SIM_LAG_NS, StampWindow


def test_without_sim_time_the_receive_time_is_the_log_time() -> None:
    assert StampWindow().stamp(1_700_000_000_123_456_789) == 1_700_000_000_123_456_789


def test_on_sim_time_a_receive_time_moves_to_sim_time_within_the_drain_window() -> None:
    system_now, sim_now, last_sim = 1_700_000_000 * 10**9, 50 * 10**9, 49_800_000_000
    window = StampWindow.on_sim_time(sim_now, system_now, last_sim)
    assert window.stamp(system_now - 100_000_000) == sim_now - 100_000_000  # 0.1 s ago in both clocks
    assert window.stamp(system_now - 500_000_000) == last_sim  # before the previous drain: held at it
    assert window.stamp(system_now + 10**6) == sim_now  # after sim now (clock skew): held at sim now


def test_after_a_long_pause_a_drain_stamps_at_most_the_lag_back() -> None:
    sim_now = 100 * 10**9
    window = StampWindow.on_sim_time(sim_now, 10**18, last_sim_ns=0)
    assert window.stamp(0) == sim_now - MAX_SIM_LAG_NS
