"""estimation.feeder without ROS: which samples count, how an operating point without a stamp is stamped,
that cleaning in poll-sized batches equals cleaning a whole bag at once, and the order the pipeline is fed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from airdamper_rig.contract import CLOCK, Topic
from airdamper_rig.estimation.feeder import (
    EstimatorInput,
    InputCleaner,
    Samples,
    feed_pipeline,
)


def samples(t_s: list[float], value: list[float], arrival_ns: list[int]) -> Samples:
    return Samples(
        np.array(t_s, dtype=float), np.array(value, dtype=float), np.array(arrival_ns, dtype=np.int64)
    )


class Calls:
    """Stands in for the pipeline's input side: every call, in order."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, list[float], list[float]]] = []

    def add_base(self, t_s: np.ndarray, u_m: np.ndarray) -> None:
        self.calls.append(("base", t_s.tolist(), u_m.tolist()))

    def add_sprung(self, t_s: np.ndarray, x_m: np.ndarray) -> None:
        self.calls.append(("sprung", t_s.tolist(), x_m.tolist()))

    def add_cam(self, t_s: np.ndarray, speed_rad_s: np.ndarray) -> None:
        self.calls.append(("cam", t_s.tolist(), speed_rad_s.tolist()))

    def add_operating_point(self, t_s: float, **value: float) -> None:
        ((key, v),) = value.items()
        self.calls.append((key, [t_s], [v]))


def test_a_jointstate_sample_counts_with_a_positive_stamp_and_a_finite_value() -> None:
    cleaner = InputCleaner()
    kept = cleaner.clean(
        {
            "base": samples(
                [1.0, 0.0, 1.1, math.nan, 1.2], [0.1, 0.2, math.nan, 0.3, 0.4], [10, 20, 30, 40, 50]
            ),
            "cam": samples([-1.0], [3.0], [60]),
            "pressure_pa": samples([math.nan, 1.05], [2e5, 2.1e5], [15, 35]),  # the first did not decode
        }
    )
    assert kept["base"].t_s.tolist() == [1.0, 1.2] and kept["base"].value.tolist() == [0.1, 0.4]
    assert kept["base"].arrival_ns.tolist() == [10, 50]
    assert not kept["sprung"].size and not kept["cam"].size
    assert kept["pressure_pa"].t_s.tolist() == [1.05] and kept["pressure_pa"].value.tolist() == [2.1e5]
    assert cleaner.received == {"base": 2, "sprung": 0, "cam": 0}
    assert cleaner.bad_messages == 3 + 1 + 1
    assert cleaner.last_arrival_ns["base"] == 50


def test_an_unstamped_operating_point_takes_the_latest_base_sample_that_had_arrived_also_across_polls() -> (
    None
):
    cleaner = InputCleaner()
    first = cleaner.clean(
        {
            "base": samples([1.0, 1.1], [0, 0], [100, 200]),
            "zeta_a": samples([0.0, 0.0], [0.3, 0.31], [50, 100]),
        }
    )
    assert first["zeta_a"].t_s.tolist() == [-math.inf, 1.0]  # before any base sample; a tie counts as arrived
    # taken after the first poll's operating points, so after 100 ns, but maybe before its base samples
    second = cleaner.clean(
        {
            "base": samples([1.2], [0], [300]),
            "k": samples([0.0], [4e4], [150]),
            "pressure_pa": samples([0.9], [2e5], [160]),
        }
    )
    assert second["k"].t_s.tolist() == [1.0] and second["pressure_pa"].t_s.tolist() == [0.9]  # its own stamp
    third = cleaner.clean({"zeta_a": samples([0.0, 0.0], [0.32, 0.33], [250, 300])})
    assert third["zeta_a"].t_s.tolist() == [1.1, 1.2]


def test_cleaning_in_poll_sized_batches_equals_cleaning_the_whole_bag_at_once() -> None:
    """The property bag replay rests on (it cleans a bag at once, the node poll by poll)."""
    rng = np.random.default_rng(7)
    streams = {}
    for key, rate_hz in {
        "base": 250.0,
        "sprung": 250.0,
        "cam": 100.0,
        "pressure_pa": 100.0,
        "zeta_a": 100.0,
    }.items():
        t = 10.0 + np.arange(0.0, 2.0, 1.0 / rate_hz)
        arrival = np.maximum.accumulate(np.round((t + rng.uniform(1e-4, 5e-3, t.size)) * 1e9)).astype(
            np.int64
        )
        value = rng.normal(size=t.size)
        value[rng.random(t.size) < 0.02] = math.nan  # bad samples
        if key == "zeta_a":
            t[:] = 0.0  # a Float64: stamped on arrival
        else:
            t[rng.random(t.size) < 0.02] = 0.0  # no stamp
        streams[key] = Samples(t, value, arrival)
    whole = InputCleaner()
    at_once = whole.clean(streams)

    polled = InputCleaner()
    parts: dict[str, list[Samples]] = {key: [] for key in at_once}
    ops_cut, taken = 10**10 - 10**7, dict.fromkeys(streams, 0)
    while any(taken[key] < s.size for key, s in streams.items()):
        joint_cut = ops_cut + int(
            rng.uniform(0, 2e6)
        )  # a poll takes the JointStates after the operating points
        batch = {}
        for key, s in streams.items():
            end = int(
                np.searchsorted(
                    s.arrival_ns, joint_cut if key in ("base", "sprung", "cam") else ops_cut, "right"
                )
            )
            batch[key], taken[key] = s.part(slice(taken[key], end)), end
        for key, kept in polled.clean(batch).items():
            parts[key].append(kept)
        ops_cut += int(rng.uniform(20e6, 80e6))
    for key, kept in at_once.items():
        np.testing.assert_array_equal(np.concatenate([p.t_s for p in parts[key]]), kept.t_s, err_msg=key)
        np.testing.assert_array_equal(np.concatenate([p.value for p in parts[key]]), kept.value, err_msg=key)
    assert polled.received == whole.received and polled.bad_messages == whole.bad_messages > 10
    assert np.isinf(at_once["zeta_a"].t_s[0]) and len(set(at_once["zeta_a"].t_s.tolist())) > 100


def test_the_pipeline_gets_the_streams_then_the_operating_points_and_each_clock_run_alone() -> None:
    pipeline = Calls()
    feed_pipeline(
        pipeline,  # type: ignore[arg-type]
        {
            "k": samples([6.5], [4e4], [1]),
            "cam": samples([5.5], [12.0], [1]),
            "base": samples([5.0, 6.0, 0.1, 0.2], [1, 2, 3, 4], [1, 2, 3, 4]),
            "pressure_pa": samples([5.9, 6.1], [2e5, 2.1e5], [1, 2]),
            "sprung": Samples.empty(),
        },
    )
    assert pipeline.calls == [
        ("base", [5.0, 6.0], [1.0, 2.0]),
        ("base", [0.1, 0.2], [3.0, 4.0]),  # the clock jumped back: the pipeline sees the restart
        ("cam", [5.5], [12.0]),
        ("pressure_pa", [5.9], [2e5]),
        ("pressure_pa", [6.1], [2.1e5]),
        ("k", [6.5], [4e4]),
    ]


def test_an_input_of_a_type_the_estimator_does_not_take_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match=r"^/clock: the estimator takes no rosgraph_msgs/msg/Clock$"):
        EstimatorInput(Topic(CLOCK.name, CLOCK.type, CLOCK.qos)).decode([b""])
