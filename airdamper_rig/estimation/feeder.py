"""The estimator's inputs, from serialized messages to the pipeline: one way for the live node and bag replay.

The live node (``nodes/transmissibility_estimator``) hands an :class:`InputFeeder` each poll's messages;
bag replay (``bag/replay``) cleans a whole bag's samples with an :class:`InputCleaner` and feeds the pipeline
in slices of bag time with :func:`feed_pipeline`. Both therefore keep the same samples and stamp them alike:

- a JointState sample counts when its stamp is positive and its value (``position[0]`` for the LVDTs,
  ``velocity[0]`` for the cam) finite; any other, and any message that does not decode, is counted in
  ``bad_messages``;
- an operating-point sample (pressure, zeta_a, k) carries its own header stamp when positive, else the time
  of the latest valid base sample that had arrived with it (``latest_base_time``, on receipt times);
- per batch, the JointState samples reach the pipeline first (base, sprung, cam; each run between clock
  jumps back alone, :func:`restart_segments`), then the operating points of each topic in arrival order.

The pipeline's results do not depend on how its samples are chunked, so a poll's batch and a replay slice
give the same points.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from airdamper_rig.cdr import (
    CdrError,
    JointStateColumns,
    decode_float64,
    decode_joint_states,
    decode_stamped_float64,
)
from airdamper_rig.contract import (
    CAM_JOINT_STATE,
    DAMPER_K,
    DAMPER_PRESSURE,
    DAMPER_ZETA_A,
    FLOAT64,
    FLUID_PRESSURE,
    JOINT_STATE,
    LVDT_BASE,
    LVDT_SPRUNG,
    Topic,
)
from airdamper_rig.estimation.pipeline import CLOCK_RESTART_S, TransmissibilityPipeline, latest_base_time
from airdamper_rig.parameters import ParameterSpec, ParameterTable


@dataclass(frozen=True)
class StreamSettings:
    """How the live node takes its inputs: LVDT subscription depth and the wall-clock poll period (a point
    is published at most that late)."""

    queue_depth: int = 2000
    poll_period_s: float = 0.05


STREAM_PARAMETERS = ParameterTable(
    [
        ParameterSpec(
            "queue_depth", "subscription queue per LVDT stream [samples]", 100, 100000, read_only=True
        ),
        ParameterSpec("poll_period_s", "wall-clock period of pipeline polls [s]", 0.01, 10.0, read_only=True),
    ]
)
SMALL_QUEUE_DEPTH = 1000
"""Queue of the 100 Hz inputs (cam, operating point) [messages]: 10 s at real time, 5 s at the tests'
real-time factor 2, where one poll (50 ms) takes 10."""

Decoder = Callable[[Sequence[bytes]], tuple[np.ndarray, np.ndarray]]
"""(stamp [s], value) per serialized message; raises CdrError when one is not the expected type."""

Taken = Sequence[tuple[bytes, int]]
"""Serialized messages of one topic, oldest first, with their receipt times [ns, system clock; 0 = none]."""


@dataclass(frozen=True)
class EstimatorInput:
    """One input topic of the estimator and the value it carries: ``column`` of a JointState (the first
    element of ``position`` or ``velocity``), the pressure of a FluidPressure, or the data of a Float64."""

    topic: Topic
    column: str = ""

    def decode(self, messages: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
        """(stamp [s], value) of each message; a Float64 has no header: stamp 0 (stamped on arrival)."""
        if self.topic.type == JOINT_STATE:
            return self.pick(decode_joint_states(messages))
        if self.topic.type == FLUID_PRESSURE:
            return decode_stamped_float64(messages)
        if self.topic.type == FLOAT64:
            return np.zeros(len(messages)), decode_float64(messages)
        raise ValueError(f"{self.topic.name}: the estimator takes no {self.topic.type}")

    def pick(self, columns: JointStateColumns) -> tuple[np.ndarray, np.ndarray]:
        """(stamp [s], value) of decoded JointStates."""
        return columns.stamp_s, getattr(columns, self.column)


# key: the pipeline's stream (add_base, add_sprung, add_cam)
JOINT_INPUTS = {
    "base": EstimatorInput(LVDT_BASE, "position"),
    "sprung": EstimatorInput(LVDT_SPRUNG, "position"),
    "cam": EstimatorInput(CAM_JOINT_STATE, "velocity"),
}
# key: the pipeline's operating-point argument
OPERATING_INPUTS = {
    "pressure_pa": EstimatorInput(DAMPER_PRESSURE),
    "zeta_a": EstimatorInput(DAMPER_ZETA_A),
    "k": EstimatorInput(DAMPER_K),
}
INPUTS = {**OPERATING_INPUTS, **JOINT_INPUTS}
"""Every input, in the order a poll takes them (the operating points before the JointStates)."""


@dataclass(frozen=True)
class Samples:
    """One stream's samples: sample time [s], value, and receipt time [ns, one clock for all streams]."""

    t_s: np.ndarray
    value: np.ndarray
    arrival_ns: np.ndarray

    @classmethod
    def empty(cls) -> Samples:
        return cls(np.empty(0), np.empty(0), np.empty(0, dtype=np.int64))

    @property
    def size(self) -> int:
        return int(self.t_s.size)

    def part(self, index: slice | np.ndarray) -> Samples:
        """The samples at ``index`` (a slice or a boolean mask)."""
        return Samples(self.t_s[index], self.value[index], self.arrival_ns[index])


def decode_taken(decode: Decoder, messages: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """``decode`` of every message at once; when one is malformed, each alone (its stamp and value NaN)."""
    try:
        return decode(messages)
    except CdrError:
        pass
    t, v = np.full(len(messages), np.nan), np.full(len(messages), np.nan)
    for i, raw in enumerate(messages):
        try:
            one = decode([raw])
        except CdrError:
            continue
        t[i], v[i] = one[0][0], one[1][0]
    return t, v


def restart_segments(t: np.ndarray) -> list[slice]:
    """The runs of ``t`` between jumps back of more than CLOCK_RESTART_S (each reaches the pipeline alone,
    so a restart inside a batch resets it just as sample by sample)."""
    cuts = [0, *(np.flatnonzero(np.diff(t) < -CLOCK_RESTART_S) + 1).tolist(), t.size]
    return [slice(a, b) for a, b in itertools.pairwise(cuts)]


def feed_pipeline(pipeline: TransmissibilityPipeline, batch: Mapping[str, Samples]) -> None:
    """Hand one batch of cleaned samples (:meth:`InputCleaner.clean`) to the pipeline: the JointState
    streams, each run between clock restarts alone, then each topic's operating points in arrival order."""
    adders = {"base": pipeline.add_base, "sprung": pipeline.add_sprung, "cam": pipeline.add_cam}
    for key, add in adders.items():
        samples = batch.get(key)
        if samples is None or not samples.size:
            continue
        for part in restart_segments(samples.t_s):
            add(samples.t_s[part], samples.value[part])
    for key in OPERATING_INPUTS:
        samples = batch.get(key)
        if samples is None:
            continue
        for t_s, value in zip(samples.t_s.tolist(), samples.value.tolist(), strict=True):
            pipeline.add_operating_point(t_s, **{key: value})


class InputCleaner:
    """Keeps the valid JointState samples and stamps the operating points, batch after batch, counting what
    it drops. Receipt times must rise from batch to batch; within a batch the operating points must have
    been received before any JointState received after them was (so every base sample that had arrived
    before an operating point is in this batch or an earlier one)."""

    def __init__(self) -> None:
        self.received = dict.fromkeys(JOINT_INPUTS, 0)
        self.bad_messages = 0
        self.last_arrival_ns = dict.fromkeys(JOINT_INPUTS, 0)  # receipt of the newest [ns]
        # valid base samples (times [s], receipts [ns]) of the batch before, and the latest one before those:
        # an operating point of this batch arrived after every base sample of the batches before that one,
        # but maybe before some of that batch's own
        self._base_before_s = -math.inf
        self._last_base = Samples.empty()

    def clean(self, batch: Mapping[str, Samples]) -> dict[str, Samples]:
        """The valid samples of each JointState stream and the stamped operating points of each topic (the
        keys of JOINT_INPUTS and OPERATING_INPUTS; a missing key has no samples)."""
        out = {key: self._valid_joint(key, batch.get(key, Samples.empty())) for key in JOINT_INPUTS}
        base = out["base"]
        earlier = self._last_base
        if base.size:
            self._base_before_s = float(earlier.t_s[-1]) if earlier.size else self._base_before_s
            self._last_base = base
        base_t = np.concatenate([earlier.t_s, base.t_s])
        base_ns = np.concatenate([earlier.arrival_ns, base.arrival_ns])
        for key in OPERATING_INPUTS:
            samples = batch.get(key, Samples.empty())
            ok = np.isfinite(samples.t_s)
            self.bad_messages += samples.size - int(np.count_nonzero(ok))
            stamped = np.where(
                samples.t_s > 0.0,
                samples.t_s,
                latest_base_time(base_t, base_ns, samples.arrival_ns, self._base_before_s),
            )
            out[key] = Samples(stamped, samples.value, samples.arrival_ns).part(ok)
        return out

    def _valid_joint(self, key: str, samples: Samples) -> Samples:
        t, v = samples.t_s, samples.value
        good = (t > 0.0) & np.isfinite(t) & np.isfinite(v)
        n_good = int(np.count_nonzero(good))
        self.bad_messages += samples.size - n_good
        if not n_good:
            return Samples.empty()
        valid = samples.part(good)
        self.received[key] += n_good
        self.last_arrival_ns[key] = int(valid.arrival_ns[-1])
        return valid


class InputFeeder(InputCleaner):
    """The live node's inputs: each poll's serialized messages, decoded (a malformed one alone, counted),
    cleaned and handed to the pipeline as bag replay hands it a bag's."""

    def __init__(self, pipeline: TransmissibilityPipeline) -> None:
        super().__init__()
        self.pipeline = pipeline

    def feed(self, taken: Mapping[str, Taken]) -> None:
        """One poll's messages per input key (:data:`INPUTS`), oldest first, with their receipt times [ns,
        system clock; 0 = none, taken as now]. The operating-point topics must have been taken before the
        JointStates: then every base sample that arrived before one of them has been taken (in this poll
        or an earlier one)."""
        decoded = {key: self._decode(inp, taken.get(key, [])) for key, inp in INPUTS.items()}
        feed_pipeline(self.pipeline, self.clean(decoded))

    @staticmethod
    def _decode(source: EstimatorInput, taken: Taken) -> Samples:
        t, v = decode_taken(source.decode, [raw for raw, _ in taken])
        arrival_ns = np.array([ns for _, ns in taken], dtype=np.int64)
        arrival_ns[arrival_ns == 0] = time.time_ns()
        return Samples(t, v, arrival_ns)
