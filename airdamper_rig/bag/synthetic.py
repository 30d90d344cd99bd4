"""Synthetic rig bags with known truth (tests, benchmarks): a stepped-sine SDOF record written with
rosbags' own Writer, the way a foreign ``ros2 bag record`` bag looks (other QoS, extra topics)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from airdamper_rig.bag.types import typestore
from airdamper_rig.cdr import encode_joint_states
from airdamper_rig.estimation.synthetic import Record, sdof_step_record

INFINITE = QosTime(sec=9223372036, nsec=854775807)


def qos(reliable: bool = True, latched: bool = False, depth: int = 1000) -> Qos:
    """An offered QoS profile as ros2 bag records it."""
    return Qos(
        QosHistory.KEEP_LAST,
        depth,
        QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        INFINITE,
        INFINITE,
        QosLiveliness.AUTOMATIC,
        INFINITE,
        False,
    )


def write_sweep_bag(
    path: Path,
    *,
    storage: str = "mcap",
    frequencies_hz: Sequence[float] = (1.5, 2.5, 3.5),
    dwell_s: Sequence[float] = (20.0, 14.0, 12.0),
    natural_frequency_hz: float = 2.478,
    damping_ratio: float = 0.15,
    seed: int = 1,
    cam: bool = True,
    extra_topics: bool = True,
    latency_s: float = 2e-3,
    version: Literal[8, 9] = 9,
    compression: str = "",
) -> tuple[Record, list[complex]]:
    """Write a stepped-sine sweep bag; returns the record and the true H(j w) per frequency.

    ``compression``: '' | 'file' | 'message' (zstd, as ``ros2 bag record --compression-mode`` writes it).
    """
    rng = np.random.default_rng(seed)
    record, truth = sdof_step_record(
        rng, frequencies_hz=frequencies_hz, dwell_s=dwell_s, natural_frequency_hz=natural_frequency_hz,
        damping_ratio=damping_ratio,
    )  # fmt: skip
    store = typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    items: list[tuple[int, str, bytes]] = []

    def add(topic: str, t_s: np.ndarray, raw: list[bytes]) -> None:
        ns = np.round((t_s + latency_s) * 1e9).astype(np.int64)
        items.extend(zip(ns.tolist(), [topic] * len(raw), raw, strict=True))

    add("/lvdt/base", record.tu, encode_joint_states(record.tu, "base", record.u))
    add("/lvdt/sprung", record.tx, encode_joint_states(record.tx, "sprung_mass", record.x))
    topics = {
        "/lvdt/base": ("sensor_msgs/msg/JointState", qos()),
        "/lvdt/sprung": ("sensor_msgs/msg/JointState", qos()),
    }
    t0, edges = float(record.tu[0]), np.cumsum([0.0, *dwell_s])
    if cam:
        tc = np.arange(t0, t0 + edges[-1], 0.02)
        f = np.asarray(frequencies_hz)[
            np.clip(np.searchsorted(edges[1:], tc - t0, side="right"), 0, len(dwell_s) - 1)
        ]
        add("/cam/joint_state", tc, encode_joint_states(tc, "cam", np.zeros_like(tc), 2 * math.pi * f))
        topics["/cam/joint_state"] = ("sensor_msgs/msg/JointState", qos(reliable=False))
    if extra_topics:
        String = store.types["std_msgs/msg/String"]
        tt = np.arange(t0, t0 + edges[-1], 1.0)
        add(
            "/chatter",
            tt,
            [bytes(store.serialize_cdr(String(data="hello"), "std_msgs/msg/String"))] * tt.size,
        )
        topics["/chatter"] = ("std_msgs/msg/String", qos(reliable=False, latched=True, depth=1))
    items.sort(key=lambda item: item[0])
    writer = Writer(path, version=version, storage_plugin=plugin)
    if compression:
        mode = {"file": CompressionMode.FILE, "message": CompressionMode.MESSAGE}[compression]
        writer.set_compression(mode, CompressionFormat.ZSTD)
    with writer:
        conns = {
            name: writer.add_connection(name, msgtype, typestore=store, offered_qos_profiles=[profile])
            for name, (msgtype, profile) in topics.items()
        }
        for ns, topic, raw in items:
            writer.write(conns[topic], ns, raw)
    return record, truth
