"""Offline replay: a bag's LVDT streams through the live estimator's pipeline -> curve.csv + curve.png.

Needs ``/lvdt/base`` and ``/lvdt/sprung`` (sensor_msgs/JointState, sample time in header.stamp); uses
``/cam/joint_state`` (velocity [rad/s] -> excitation frequency), ``/damper/pressure`` (FluidPressure),
``/damper/zeta_a`` and ``/damper/k`` (Float64) when present. Samples are decoded in bulk
(:mod:`airdamper_rig.cdr`), kept and stamped by the live node's rules (:mod:`airdamper_rig.estimation.
feeder`) and fed in bag (arrival) order in slices of ``FEED_PERIOD_S`` of bag time, polling after each
slice, as the live node sees them arrive. Every dwell (a stretch at one
frequency) leaves a record; replay_bag writes them to dwells.csv beside curve.csv, with the reason for
each dwell that gave no point.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__Float64MultiArray as Float64MultiArray

from airdamper_rig import contract
from airdamper_rig.bag.errors import BagError
from airdamper_rig.bag.fastread import NotIndexedError, Payloads, read_mcap_topics
from airdamper_rig.bag.reader import Bag, open_bag
from airdamper_rig.cdr import CdrError, JointStateColumns, decode_joint_state_rows, decode_joint_states
from airdamper_rig.estimation.curve import TransmissibilityPoint, write_curve_csv
from airdamper_rig.estimation.dwell import DwellRecord, write_dwells_csv
from airdamper_rig.estimation.feeder import (
    JOINT_INPUTS,
    OPERATING_INPUTS,
    InputCleaner,
    Samples,
    feed_pipeline,
)
from airdamper_rig.estimation.pipeline import EstimatorConfig, TransmissibilityPipeline
from airdamper_rig.model.geometry import RigGeometry

REQUIRED_TOPICS = {t.name: t.type for t in (contract.LVDT_BASE, contract.LVDT_SPRUNG)}
OPTIONAL_TOPICS = {
    i.topic.name: i.topic.type
    for i in (*JOINT_INPUTS.values(), *OPERATING_INPUTS.values())
    if i.topic.name not in REQUIRED_TOPICS
}
FEED_PERIOD_S = 0.5  # = the pipeline's update period; its grid evaluation makes the result independent of it


class Stream(Samples):
    """One topic's samples as the live node keeps them: sample time [s], value, arrival (bag) time [ns]."""

    @property
    def bag_ns(self) -> np.ndarray:
        return self.arrival_ns


@dataclass
class BagStreams:
    """Everything replay uses from a bag; optional streams are None when the topic is absent."""

    base: Stream
    sprung: Stream
    cam: Stream | None = None
    operating: dict[str, Stream] = field(default_factory=dict)  # "pressure_pa", "zeta_a", "k"

    @property
    def n_samples(self) -> int:
        """LVDT samples (base + sprung)."""
        return self.base.size + self.sprung.size


def _check_topics(bag: Path, types: dict[str, set[str]]) -> None:
    for topic, expected in {**REQUIRED_TOPICS, **OPTIONAL_TOPICS}.items():
        found = types.get(topic)
        if found and expected not in found:
            raise BagError(
                f"bag {bag}: topic {topic} has type {', '.join(sorted(found))}, expected {expected}"
            )
    missing = [t for t in REQUIRED_TOPICS if t not in types]
    if missing:
        have = ", ".join(sorted(types)) or "no topics"
        raise BagError(
            f"bag {bag} lacks {' and '.join(missing)} (sensor_msgs/JointState); replay needs /lvdt/base "
            f"and /lvdt/sprung, the bag has: {have}"
        )


@dataclass
class _Raw:
    """One topic's serialized messages: a list of bytes (generic reader) or bulk payloads (MCAP fast path)."""

    bag_ns: np.ndarray
    payloads: list[bytes] | Payloads

    @property
    def size(self) -> int:
        return int(self.bag_ns.size)

    def joint_states(self) -> JointStateColumns:
        if isinstance(self.payloads, list):
            return decode_joint_states(self.payloads)
        n = self.size
        stamp, pos, vel = np.empty(n), np.empty(n), np.empty(n)
        for where, rows in self.payloads.groups:
            cols = decode_joint_state_rows(rows)
            stamp[where], pos[where], vel[where] = cols.stamp_s, cols.position, cols.velocity
        return JointStateColumns(stamp, pos, vel)

    def as_bytes(self) -> list[bytes]:
        if isinstance(self.payloads, list):
            return self.payloads
        out: list[bytes] = [b""] * self.size
        for where, rows in self.payloads.groups:
            for i, row in zip(where.tolist(), rows, strict=True):
                out[i] = row.tobytes()
        return out


def _generic(bag: Bag, topics: list[str]) -> dict[str, _Raw]:
    data: dict[str, list[bytes]] = {t: [] for t in topics}
    stamps: dict[str, list[int]] = {t: [] for t in topics}
    for connection, timestamp, raw in bag.messages(topics):
        data[connection.topic].append(raw)
        stamps[connection.topic].append(timestamp)
    return {t: _Raw(np.asarray(stamps[t], dtype=np.int64), data[t]) for t in data}


def _fast(bag: Bag, topics: list[str]) -> dict[str, _Raw] | None:
    """The MCAP bulk path, when every file is an indexed MCAP file and the counts check out."""
    if bag.compression_mode == "message" or not all(isinstance(s, McapReader) for s in bag.storages):
        return None
    keys = {(t, bag.connections[t].msgtype) for t in topics}
    merged = {t: Payloads() for t in topics}
    for s in bag.storages:
        channels = {c.id: c.topic for c in s.connections if (c.topic, c.msgtype) in keys}
        try:
            part = read_mcap_topics(Path(str(s.path)), channels, merged)
        except (NotIndexedError, ValueError, IndexError, struct.error):
            return None
        expected: dict[str, int] = {}
        for c in s.connections:
            if c.id in channels:
                expected[c.topic] = expected.get(c.topic, 0) + c.msgcount
        if any(part[t].count != n for t, n in expected.items()):
            return None  # a chunk without message indexes: let the generic reader see everything
        for topic, payloads in part.items():
            merged[topic].add(
                np.concatenate(payloads.bag_ns) if payloads.bag_ns else np.empty(0, np.int64),
                [(where, rows) for where, rows in payloads.groups],
            )
    out = {}
    for topic, payloads in merged.items():
        ns = np.concatenate(payloads.bag_ns) if payloads.bag_ns else np.empty(0, dtype=np.int64)
        if ns.size > 1 and np.any(np.diff(ns) < 0):
            return None  # files overlap in time: keep the generic reader's merged order
        out[topic] = _Raw(ns, payloads)
    return out


def load_streams(bag: Path | str, *, fast: bool = True) -> BagStreams:
    """Read and decode the replay topics of a bag (any storage, any extra topics).

    ``fast`` uses the MCAP bulk path when the bag allows it (same result as the generic reader).
    """
    bag = Path(bag)
    wanted = {**REQUIRED_TOPICS, **OPTIONAL_TOPICS}
    with open_bag(bag) as opened:
        types = {name: {c.msgtype} for name, c in opened.connections.items()}
        _check_topics(bag, types)
        topics = [t for t, c in opened.connections.items() if t in wanted and c.msgtype == wanted[t]]
        raw = (_fast(opened, topics) if fast else None) or _generic(opened, topics)
    for topic in REQUIRED_TOPICS:
        if topic not in raw or not raw[topic].size:
            raise BagError(f"bag {bag}: topic {topic} has no messages; replay needs samples on it")
    try:
        return _decode(raw)
    except CdrError as exc:
        raise BagError(f"bag {bag}: undecodable message: {exc}") from None


def _decode(raw: dict[str, _Raw]) -> BagStreams:
    """Every message decoded (CdrError on a malformed one), then kept and stamped by the live node's rules
    (estimation.feeder.InputCleaner), on the whole bag at once."""
    decoded: dict[str, Samples] = {}
    for key, source in (JOINT_INPUTS | OPERATING_INPUTS).items():
        topic = raw.get(source.topic.name)
        if topic is None or not topic.size:
            continue
        if key in JOINT_INPUTS:
            t, value = source.pick(topic.joint_states())
        else:
            t, value = source.decode(topic.as_bytes())
        decoded[key] = Samples(t, value, topic.bag_ns)
    kept = {key: Stream(s.t_s, s.value, s.arrival_ns) for key, s in InputCleaner().clean(decoded).items()}
    return BagStreams(
        base=kept["base"],
        sprung=kept["sprung"],
        cam=kept["cam"] if "cam" in decoded else None,
        operating={key: kept[key] for key in OPERATING_INPUTS if key in decoded},
    )


def run_pipeline(
    streams: BagStreams,
    config: EstimatorConfig,
    feed_period_s: float = FEED_PERIOD_S,
    geometry: RigGeometry | None = None,
    dwells_out: list[DwellRecord] | None = None,
) -> list[TransmissibilityPoint]:
    """Feed the streams to a TransmissibilityPipeline (with the model of ``geometry``, as the live node
    has it) in arrival order, ``feed_period_s`` of bag time at a time (estimation.feeder.feed_pipeline); all
    points, finish() included. The dwell records go to ``dwells_out``."""
    pipeline = TransmissibilityPipeline(config, geometry)
    dwells = dwells_out if dwells_out is not None else []
    step = int(feed_period_s * 1e9)
    inputs: dict[str, Stream] = {"base": streams.base, "sprung": streams.sprung, **streams.operating}
    if streams.cam is not None:
        inputs["cam"] = streams.cam
    first = min(int(s.bag_ns[0]) for s in inputs.values() if s.size)
    last = max(int(s.bag_ns[-1]) for s in inputs.values() if s.size)
    edges = np.arange(first + step, last + 2 * step, step, dtype=np.int64)
    cuts = {key: np.searchsorted(s.bag_ns, edges, side="left") for key, s in inputs.items()}
    points: list[TransmissibilityPoint] = []
    for k in range(edges.size):
        feed_pipeline(
            pipeline,
            {key: s.part(slice(cuts[key][k - 1] if k else 0, cuts[key][k])) for key, s in inputs.items()},
        )
        points.extend(pipeline.poll())
        dwells.extend(pipeline.poll_dwells())
    points.extend(pipeline.finish())
    dwells.extend(pipeline.poll_dwells())
    return points


def recorded_points(bag: Path | str) -> list[dict[str, float]]:
    """The live estimator's points recorded on /transmissibility/point (nodes/transmissibility_msgs.py's
    encoding: ``layout.dim[0].label`` = comma-joined columns, ``data`` in that order), in recording order;
    [] when the topic is absent."""
    from airdamper_rig.bag.types import typestore

    rows = []
    with open_bag(bag) as opened:
        topic = contract.TRANSMISSIBILITY_POINT.name
        if topic not in opened.connections:
            return []
        for c, _, data in opened.messages([topic]):
            msg = cast(Float64MultiArray, typestore().deserialize_cdr(data, c.msgtype))
            labels = msg.layout.dim[0].label.split(",") if msg.layout.dim else []
            rows.append(dict(zip(labels, (float(v) for v in msg.data), strict=False)))
    return rows


def replay_bag(
    bag: Path,
    out_dir: Path,
    geometry: RigGeometry | None = None,
    config: EstimatorConfig | None = None,
    dwells_out: list[DwellRecord] | None = None,
) -> list[TransmissibilityPoint]:
    """Replay a bag offline: returns the points and writes ``out_dir``/curve.csv, dwells.csv (every dwell,
    with the reason when it gave no point; also appended to ``dwells_out``) and curve.png."""
    geometry = geometry or RigGeometry()
    config = config or EstimatorConfig(natural_frequency_hz=geometry.natural_frequency_hz)
    streams = load_streams(bag)
    dwells: list[DwellRecord] = []
    points = run_pipeline(streams, config, geometry=geometry, dwells_out=dwells)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_curve_csv(points, out_dir / "curve.csv")
    write_dwells_csv(dwells, out_dir / "dwells.csv")
    if dwells_out is not None:
        dwells_out.extend(dwells)
    _plot(points, geometry, out_dir / "curve.png", title=f"replay of {Path(bag).name}")
    return points


def _plot(points: list[TransmissibilityPoint], geometry: RigGeometry, path: Path, title: str) -> None:
    from airdamper_rig.estimation.plot import plot_curve

    plot_curve(points, geometry, path, title=title)
