"""Bag layer without ROS: crash-safe writer, reader errors, bulk CDR, play timing, offline replay."""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from airdamper_rig.bag.errors import BagError
from airdamper_rig.bag.play import PlayOptions, bag_time_ns, schedule
from airdamper_rig.bag.reader import bag_info, format_info
from airdamper_rig.bag.replay import load_streams, recorded_points, replay_bag, run_pipeline
from airdamper_rig.bag.synthetic import qos, write_sweep_bag
from airdamper_rig.bag.types import message_definition, typestore
from airdamper_rig.bag.writer import BagWriter
from airdamper_rig.cdr import CdrError, decode_joint_states, encode_joint_states, joint_state_layout
from airdamper_rig.estimation.pipeline import EstimatorConfig

AIRDAMPER = [sys.executable, "-m", "airdamper_rig.cli.main"]
JS = "sensor_msgs/msg/JointState"
FN_HZ = 2.478


def _airdamper(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*AIRDAMPER, *args], capture_output=True, text=True, timeout=120)


def _js_writer(path: Path, storage: str, **kw: float) -> tuple[BagWriter, object]:
    writer = BagWriter(path, storage=storage, **kw)
    msgdef, rihs01 = message_definition(JS)
    conn = writer.add_topic("/lvdt/base", JS, msgdef=msgdef, rihs01=rihs01, offered_qos_profiles=[qos()])
    return writer, conn


def _read_all(path: Path) -> list[tuple[str, int, bytes]]:
    with Reader(path) as reader:
        return [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_writer_is_readable_after_each_flush_without_close(tmp_path: Path, storage: str) -> None:
    writer, conn = _js_writer(tmp_path / "bag", storage)
    raw = encode_joint_states(np.arange(300) * 1e-3, "base", np.arange(300) * 1e-6)
    for i, data in enumerate(raw[:200]):
        writer.write(conn, 10**9 + i * 10**6, data)
    writer.flush()
    for i, data in enumerate(raw[200:], start=200):
        writer.write(conn, 10**9 + i * 10**6, data)  # not flushed: a SIGKILL now loses only these
    got = _read_all(tmp_path / "bag")  # the writer is still open, as after a SIGKILL
    assert [d for _, _, d in got] == raw[:200]
    assert bag_info(tmp_path / "bag").message_count == 200
    writer.close()
    got = _read_all(tmp_path / "bag")
    assert [d for _, _, d in got] == raw
    with Reader(tmp_path / "bag") as reader:
        (c,) = reader.connections
        assert c.msgcount == 300 and c.ext.offered_qos_profiles == [qos()]
        assert c.digest.startswith("RIHS01_") and "float64[] position" in c.msgdef.data


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("split", [{"max_bag_duration_s": 0.25}, {"max_bag_size_bytes": 4000}])
def test_writer_splits_by_duration_or_size(tmp_path: Path, storage: str, split: dict) -> None:
    writer, conn = _js_writer(tmp_path / "bag", storage, **split)
    raw = encode_joint_states(np.arange(1000) * 1e-3, "base", np.arange(1000) * 1e-6)
    for i, data in enumerate(raw):
        writer.write(conn, 10**9 + i * 10**6, data)
        if i % 100 == 0:
            writer.flush()
    writer.close()
    files = sorted(p.name for p in (tmp_path / "bag").iterdir() if p.suffix in {".mcap", ".db3"})
    assert len(files) >= 4, files
    assert [d for _, _, d in _read_all(tmp_path / "bag")] == raw
    assert bag_info(tmp_path / "bag").message_count == 1000


def test_writer_refuses_existing_dir_and_bad_storage(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="exists already"):
        BagWriter(tmp_path)
    with pytest.raises(BagError, match="storage must be one of"):
        BagWriter(tmp_path / "x", storage="rosbag1")


def test_writer_orders_each_batch_and_clamps_time_going_backwards(tmp_path: Path) -> None:
    writer, conn = _js_writer(tmp_path / "bag", "mcap")
    raw = encode_joint_states(np.arange(4.0), "base", np.zeros(4))
    for ts, data in zip((5, 3, 7), raw, strict=False):
        writer.write(conn, ts * 10**9, data)
    writer.flush()  # a batch goes to disk in time order (topics are drained one after the other)
    writer.write(conn, 6 * 10**9, raw[3])  # the clock stepped back across a flush: clamped
    writer.flush()  # unindexed reading needs time order
    got = _read_all(tmp_path / "bag")
    assert [t for _, t, _ in got] == [3 * 10**9, 5 * 10**9, 7 * 10**9, 7 * 10**9]
    assert [d for _, _, d in got] == [raw[1], raw[0], raw[2], raw[3]]
    writer.close()


def _rosbags_joint_state(
    stamp: float, frame: str, names: list[str], pos: list[float], vel: list[float]
) -> bytes:
    store = typestore()
    T, H, J = (store.types[n] for n in ("builtin_interfaces/msg/Time", "std_msgs/msg/Header", JS))
    sec, nsec = divmod(round(stamp * 1e9), 10**9)
    msg = J(
        header=H(stamp=T(sec=sec, nanosec=nsec), frame_id=frame),
        name=names,
        position=np.array(pos, dtype=float),
        velocity=np.array(vel, dtype=float),
        effort=np.array([], dtype=float),
    )
    return bytes(store.serialize_cdr(msg, JS))


def test_bulk_decode_matches_rosbags_for_any_layout() -> None:
    cases = [
        (1.25, "", ["base"], [1e-3], []),
        (2.5, "lab", ["cam"], [0.5], [12.5]),
        (3.75, "x", ["a", "bb"], [1.0, 2.0], [4.0, 5.0]),
        (4.0, "", [], [], []),
        (5.5, "", ["bas"], [2e-3], []),  # same length as "base"... structure differs: fallback path
        (6.5, "", ["base"], [3e-3], []),
    ]
    raw = [_rosbags_joint_state(*c) for c in cases]
    cols = decode_joint_states(raw)
    np.testing.assert_allclose(cols.stamp_s, [c[0] for c in cases])
    np.testing.assert_array_equal(cols.position, [c[3][0] if c[3] else np.nan for c in cases])
    np.testing.assert_array_equal(cols.velocity, [c[4][0] if c[4] else np.nan for c in cases])
    store = typestore()
    ours = encode_joint_states(np.array([7.125]), "cam", np.array([0.25]), np.array([-3.0]), frame_id="f")
    msg = store.deserialize_cdr(ours[0], JS)
    assert (msg.name, msg.header.frame_id, msg.position[0], msg.velocity[0]) == (["cam"], "f", 0.25, -3.0)
    assert msg.header.stamp.sec == 7 and msg.header.stamp.nanosec == 125_000_000
    with pytest.raises(CdrError, match="little-endian CDR"):
        joint_state_layout(b"\x00\x00" + raw[0][2:])
    with pytest.raises(CdrError, match="truncated"):
        decode_joint_states([raw[0][:20]])


def test_play_schedule_keeps_recorded_spacing() -> None:
    records = [("c", ns, b"") for ns in (10_000_000_000, 10_100_000_000, 10_600_000_000, 11_000_000_000)]
    due = list(schedule(records, 10_000_000_000, PlayOptions(rate=2.0, start_offset_s=0.1)))
    assert [round(d.wall_offset_s, 9) for d in due] == [0.0, 0.25, 0.45]
    assert bag_time_ns(0.25, 10_000_000_000, PlayOptions(rate=2.0, start_offset_s=0.1)) == 10_600_000_000
    with pytest.raises(ValueError, match="--rate"):
        PlayOptions(rate=0.0)
    with pytest.raises(ValueError, match="--start-offset"):
        PlayOptions(start_offset_s=-1.0)


@pytest.fixture(scope="module")
def sweep_bags(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Path], list[complex]]:
    """The same synthetic sweep in both storages, written by rosbags' Writer (a foreign bag)."""
    root = tmp_path_factory.mktemp("sweep")
    bags = {}
    for storage, version in (("mcap", 9), ("sqlite3", 8)):
        bags[storage] = root / storage
        _, truth = write_sweep_bag(bags[storage], storage=storage, version=version)
    return bags, truth


def test_replay_recovers_the_true_transmissibility(sweep_bags: tuple, tmp_path: Path) -> None:
    bags, truth = sweep_bags
    points = replay_bag(bags["mcap"], tmp_path / "out")
    assert len(points) == len(truth)
    for p, h in zip(sorted(points, key=lambda q: q.frequency_hz), truth, strict=True):
        assert p.mt1 == pytest.approx(abs(h), rel=3e-3)
        assert p.phase_deg == pytest.approx(math.degrees(np.angle(h)), abs=0.5)
        assert p.lambda_ == pytest.approx(p.frequency_hz / FN_HZ, rel=1e-3)
    rows = (tmp_path / "out" / "curve.csv").read_text().splitlines()
    assert rows[0].startswith("frequency_hz,lambda,mt1,phase_deg,mt1_std") and len(rows) == 1 + len(truth)
    assert (tmp_path / "out" / "curve.png").stat().st_size > 10_000


def test_replay_same_numbers_from_both_storages_and_without_cam(sweep_bags: tuple, tmp_path: Path) -> None:
    bags, truth = sweep_bags
    config = EstimatorConfig(natural_frequency_hz=FN_HZ)
    a = run_pipeline(load_streams(bags["mcap"]), config)
    b = run_pipeline(load_streams(bags["sqlite3"]), config)
    assert [p.as_row() for p in a] == [p.as_row() for p in b]
    no_cam = tmp_path / "nocam"
    write_sweep_bag(no_cam, cam=False, extra_topics=False)
    c = run_pipeline(load_streams(no_cam), config)  # frequency found from u itself
    assert len(c) == len(truth)
    for p, h in zip(sorted(c, key=lambda q: q.frequency_hz), truth, strict=True):
        assert p.mt1 == pytest.approx(abs(h), rel=5e-3)


def test_info_lists_topics_types_counts_rates(sweep_bags: tuple) -> None:
    bags, _ = sweep_bags
    info = bag_info(bags["sqlite3"])
    by_name = {t.name: t for t in info.topics}
    assert info.storage == "sqlite3" and set(by_name) >= {"/lvdt/base", "/lvdt/sprung", "/chatter"}
    assert by_name["/lvdt/base"].msgtype == JS and by_name["/lvdt/base"].count == 23000
    assert by_name["/lvdt/base"].rate_hz == pytest.approx(500.0, rel=1e-2)
    assert (
        by_name["/chatter"].reliability == "best_effort"
        and by_name["/chatter"].durability == "transient_local"
    )
    assert re.search(
        r"/lvdt/sprung +sensor_msgs/msg/JointState +count=22998 +rate=(499.9|500.0)", format_info(info)
    )
    out = _airdamper("bag", "info", str(bags["mcap"]))
    assert out.returncode == 0 and "count=23000" in out.stdout and "mcap" in out.stdout


def _truncated_copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    (data,) = [p for p in dst.iterdir() if p.suffix == ".mcap"]
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    return dst


def _foreign_bag(path: Path, topics: dict[str, str]) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for name, msgtype in topics.items():
            conn = writer.add_connection(name, msgtype, typestore=typestore())
            writer.write(
                conn, 1, bytes(typestore().serialize_cdr(typestore().types[msgtype](data=1.0), msgtype))
            )
    return path


def test_bad_inputs_give_clear_errors(sweep_bags: tuple, tmp_path: Path) -> None:
    bags, _ = sweep_bags
    (tmp_path / "empty").mkdir()
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    cases = {
        "missing": (tmp_path / "nope", "does not exist"),
        "empty": (tmp_path / "empty", "has no metadata.yaml"),
        "junk": (tmp_path / "junk.mcap", "cannot open bag"),
        "truncated": (_truncated_copy(bags["mcap"], tmp_path / "cut"), "cannot open bag"),
        "no lvdt": (
            _foreign_bag(tmp_path / "nolvdt", {"/damper/k": "std_msgs/msg/Float64"}),
            "lacks /lvdt/base and /lvdt/sprung",
        ),
        "wrong type": (
            _foreign_bag(tmp_path / "wrong", {"/lvdt/base": "std_msgs/msg/Float64"}),
            "has type std_msgs/msg/Float64, expected sensor_msgs/msg/JointState",
        ),
    }
    for name, (path, reason) in cases.items():
        with pytest.raises(BagError, match=reason):
            load_streams(path)
        out = _airdamper("bag", "replay", str(path), "--out", str(tmp_path / f"out_{name}"))
        assert out.returncode == 2, (name, out.stderr)
        assert reason.split(" (")[0] in out.stderr and "Traceback" not in out.stderr, (name, out.stderr)
    out = _airdamper("bag", "info", str(tmp_path / "empty"))
    assert out.returncode == 2 and "no metadata.yaml" in out.stderr and "Traceback" not in out.stderr


def test_mcap_bulk_path_equals_generic_reader(sweep_bags: tuple, tmp_path: Path) -> None:
    bags, _ = sweep_bags
    # our writer, split into files and never closed (as after SIGKILL): chunks + indexes, no summary
    writer = BagWriter(tmp_path / "ours", storage="mcap", max_bag_duration_s=10.0)
    with Reader(bags["mcap"]) as reader:
        conns = {c.topic: writer.add_topic(c.topic, c.msgtype) for c in reader.connections}
        for i, (c, t, data) in enumerate(reader.messages()):
            writer.write(conns[c.topic], t, data)
            if i % 2000 == 1999:
                writer.flush()  # files split at a flush, as the recorder flushes every 0.5 s
    writer.flush()
    assert len([p for p in (tmp_path / "ours").iterdir() if p.suffix == ".mcap"]) >= 4
    for bag in (bags["mcap"], tmp_path / "ours"):
        fast, generic = load_streams(bag), load_streams(bag, fast=False)
        for name in ("base", "sprung", "cam"):
            a, b = getattr(fast, name), getattr(generic, name)
            np.testing.assert_array_equal(a.t_s, b.t_s)
            np.testing.assert_array_equal(a.value, b.value)
            np.testing.assert_array_equal(a.bag_ns, b.bag_ns)
    writer.close()


SAMPLE_BAG = Path(__file__).resolve().parents[1] / "bags" / "sim_sweep"


def test_sample_bag_replays_from_the_cli(tmp_path: Path) -> None:
    assert sum(p.stat().st_size for p in SAMPLE_BAG.iterdir()) < 2_000_000
    out = _airdamper("bag", "replay", str(SAMPLE_BAG), "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    rows = (tmp_path / "curve.csv").read_text().splitlines()
    assert len(rows) >= 3  # header + a few dwell points
    # the live estimator's points, recorded in the same bag: replay gives the same numbers
    live = recorded_points(SAMPLE_BAG)
    replayed = sorted(replay_bag(SAMPLE_BAG, tmp_path / "again"), key=lambda p: p.frequency_hz)
    assert len(live) == len(replayed) >= 2
    for row, point in zip(sorted(live, key=lambda r: r["frequency_hz"]), replayed, strict=True):
        for column in ("frequency_hz", "mt1", "phase_deg", "mt1_std", "n_base", "n_sprung", "t_start_s"):
            assert point.as_row()[column] == pytest.approx(row[column], rel=1e-9, abs=1e-12), column


# -- foreign bags (equivalents of rosbag2's test bags, written by foreign writers) -------------------------

V4_QOS_STORAGE = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: {durability}\n  deadline:\n"
    "    sec: 2147483647\n"
    "    nsec: 4294967295\n  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n  liveliness: 1\n"
    "  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  avoid_ros_namespace_conventions: false"
)


def _v4_talker_bag(path: Path, *, stated_count: int = 20) -> list[bytes]:
    """A ros2 bag v4 talker bag (plain sqlite3): /topic String and /rosout Log, 10 each, whose metadata.yaml
    states other QoS (deadline 0 instead of 'infinite') and other topic ids than the storage holds."""
    import sqlite3

    store = typestore()
    strings = [
        bytes(
            store.serialize_cdr(
                store.types["std_msgs/msg/String"](data=f"Hello World: {i}"), "std_msgs/msg/String"
            )
        )
        for i in range(10)
    ]
    log_type = store.types["rcl_interfaces/msg/Log"]
    stamp = store.types["builtin_interfaces/msg/Time"](sec=1585866235, nanosec=0)
    logs = [
        bytes(store.serialize_cdr(log_type(stamp=stamp, level=20, name="talker", msg=f"Publishing {i}",
                                           file="t.cpp", function="f", line=1), "rcl_interfaces/msg/Log"))
        for i in range(10)
    ]  # fmt: skip
    path.mkdir()
    conn = sqlite3.connect(path / "talker.db3")
    conn.executescript(
        "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, "
        "serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);"
        "CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, "
        "timestamp INTEGER NOT NULL, "
        "data BLOB NOT NULL); CREATE INDEX timestamp_idx ON messages (timestamp ASC);"
    )
    topics = [(1, "/rosout", "rcl_interfaces/msg/Log", 1), (2, "/parameter_events",
              "rcl_interfaces/msg/ParameterEvent", 2), (3, "/topic", "std_msgs/msg/String", 2)]  # fmt: skip
    for tid, name, msgtype, durability in topics:
        qos_text = V4_QOS_STORAGE.format(durability=durability)
        conn.execute("INSERT INTO topics VALUES(?, ?, ?, 'cdr', ?)", (tid, name, msgtype, qos_text))
    t0 = 1585866235112411371
    for i in range(10):
        conn.execute(
            "INSERT INTO messages (topic_id, timestamp, data) VALUES(1, ?, ?)",
            (t0 + i * 500_000_000, logs[i]),
        )
        t_string = t0 + 197697 + i * 503_455_230
        conn.execute(
            "INSERT INTO messages (topic_id, timestamp, data) VALUES(3, ?, ?)", (t_string, strings[i])
        )
    conn.commit()
    conn.close()
    meta_qos = V4_QOS_STORAGE.replace("2147483647", "0").replace("4294967295", "0")
    entries = [("/topic", "std_msgs/msg/String", 10), ("/rosout", "rcl_interfaces/msg/Log", 10),
               ("/parameter_events", "rcl_interfaces/msg/ParameterEvent", 0)]  # fmt: skip
    topic_yaml = "".join(
        f"    - topic_metadata:\n        name: {n}\n        type: {t}\n        serialization_format: cdr\n"
        f"        offered_qos_profiles: {json.dumps(meta_qos.format(durability=2))}\n"
        f"      message_count: {c}\n"
        for n, t, c in entries
    )
    (path / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 4\n  storage_identifier: sqlite3\n  relative_file_paths:\n"
        "    - talker.db3\n  duration:\n    nanoseconds: 4531096768\n  starting_time:\n"
        f"    nanoseconds_since_epoch: {t0}\n  message_count: {stated_count}\n  topics_with_message_count:\n"
        f'{topic_yaml}  compression_format: ""\n  compression_mode: ""\n'
    )
    return strings


def test_v4_talker_bag_whose_metadata_qos_differs_reads_every_message(tmp_path: Path) -> None:
    from airdamper_rig.bag.reader import Bag

    strings = _v4_talker_bag(tmp_path / "talker")
    with Reader(tmp_path / "talker") as reader:  # the foreign library's own reader finds nothing: the bug
        assert reader.message_count == 20 and not list(reader.messages())
    with Bag(tmp_path / "talker") as bag:
        got = list(bag.messages())
        assert len(got) == bag.message_count == 20 and not bag.warnings
        assert [d for c, _, d in got if c.topic == "/topic"] == strings
        assert bag.start_ns == 1585866235112411371
    out = _airdamper("bag", "info", str(tmp_path / "talker"))
    assert out.returncode == 0 and "Start:        1585866235.112411371 s" in out.stdout, out
    assert re.search(r"/topic +std_msgs/msg/String +count=10", out.stdout) and out.stderr == ""
    # a metadata.yaml that counts otherwise: a warning, and the storage wins
    _v4_talker_bag(tmp_path / "stale", stated_count=12)
    out = _airdamper("bag", "info", str(tmp_path / "stale"))
    assert out.returncode == 0 and "Messages:     20" in out.stdout
    assert "warning: metadata.yaml counts 12 messages, the storage files hold 20" in out.stderr


def test_replay_ignores_metadata_qos_that_differs_from_the_storage(sweep_bags: tuple, tmp_path: Path) -> None:
    bags, truth = sweep_bags
    shutil.copytree(bags["sqlite3"], tmp_path / "bag")
    meta = tmp_path / "bag" / "metadata.yaml"
    meta.write_text(
        meta.read_text().replace("depth: 1000", "depth: 7").replace("reliability: 1", "reliability: 2")
    )
    with Reader(tmp_path / "bag") as reader:
        lvdt = [c for c in reader.connections if c.topic.startswith("/lvdt/")]
        assert not list(reader.messages(lvdt))  # rosbags matches connections by QoS too
    streams = load_streams(tmp_path / "bag")
    assert streams.base.size == 23000
    assert len(run_pipeline(streams, EstimatorConfig(natural_frequency_hz=FN_HZ))) == len(truth)


@pytest.mark.parametrize(
    ("storage", "compression"), [("sqlite3", "file"), ("mcap", "file"), ("sqlite3", "message")]
)
def test_compressed_bags_are_reported_and_read(tmp_path: Path, storage: str, compression: str) -> None:
    from airdamper_rig.bag.reader import Bag

    bag = tmp_path / "bag"
    write_sweep_bag(bag, storage=storage, compression=compression, frequencies_hz=[2.0], dwell_s=[12.0])
    files = sorted(p.name for p in bag.iterdir() if p.name != "metadata.yaml")
    suffix = {"sqlite3": ".db3", "mcap": ".mcap"}[storage]
    assert files == [f"bag{suffix}.zstd" if compression == "file" else f"bag{suffix}"]
    out = _airdamper("bag", "info", str(bag))
    assert out.returncode == 0, out.stderr
    assert f"Compression:  zstd ({compression})" in out.stdout and "1 file(s)" in out.stdout
    assert files[0] in out.stdout and "count=6000" in out.stdout
    with Bag(bag) as opened:
        assert sum(1 for _ in opened.messages()) == opened.message_count > 12000
        _, _, first = next(opened.messages(["/lvdt/base"]))
        assert bytes(first[:4]) == b"\x00\x01\x00\x00"  # decompressed CDR
    assert load_streams(bag).base.size == 6000


def test_mcap_chunk_compression_is_reported(tmp_path: Path) -> None:
    out = _airdamper("bag", "info", str(SAMPLE_BAG))
    assert out.returncode == 0 and "Compression:  zstd (mcap chunks)" in out.stdout


def _mcap_library_bag(path: Path, n: int) -> list[bytes]:
    """A bag directory holding one MCAP file from the `mcap` package's writer (zstd chunks), no metadata."""
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapLibWriter

    msgdef, rihs01 = message_definition(JS)
    raw = encode_joint_states(np.arange(n) * 1e-3, "base", np.arange(n) * 1e-6)
    path.mkdir()
    with (path / "cut_0.mcap").open("wb") as f:
        writer = McapLibWriter(f, compression=CompressionType.ZSTD, chunk_size=64 * 1024)
        writer.start(profile="ros2", library="mcap-python")
        schema = writer.register_schema(JS, "ros2msg", msgdef.encode())
        channel = writer.register_channel("/lvdt/base", "cdr", schema, {"topic_type_hash": rihs01})
        for i, data in enumerate(raw):
            writer.add_message(channel, log_time=10**9 + i * 10**6, data=data, publish_time=10**9 + i * 10**6)
        writer.finish()
    return raw


def test_reindex_recovers_a_half_written_mcap_like_mcap_recover(tmp_path: Path) -> None:
    from mcap.stream_reader import StreamReader

    from airdamper_rig.bag.reader import Bag

    bag = tmp_path / "cut"
    raw = _mcap_library_bag(bag, 40000)
    data = (bag / "cut_0.mcap").read_bytes()
    (bag / "cut_0.mcap").write_bytes(data[: len(data) // 2])
    official = 0
    with contextlib.suppress(Exception), (bag / "cut_0.mcap").open("rb") as f:
        for rec in StreamReader(f, skip_magic=False).records:
            official += type(rec).__name__ == "Message"
    assert 10000 < official < 40000
    out = _airdamper("bag", "info", str(bag))
    assert out.returncode == 2 and "airdamper bag reindex" in out.stderr and len(out.stderr.splitlines()) == 1
    out = _airdamper("bag", "reindex", str(bag))
    assert out.returncode == 0 and "cut off" in out.stdout, out
    with Bag(bag) as opened:
        got = [d for _, _, d in opened.messages()]
        assert len(got) == opened.message_count >= official and not opened.warnings
        assert got == raw[: len(got)]  # every message before the cut, in order
    with (bag / "cut_0.mcap").open("rb") as f:  # the official reader: indexed and complete again
        import mcap.reader

        summary = mcap.reader.make_reader(f).get_summary()
        assert summary.statistics.message_count == len(got) and summary.chunk_indexes
    out = _airdamper("bag", "info", str(bag))
    assert out.returncode == 0 and f"count={len(got)}" in out.stdout, out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_reindex_rebuilds_metadata_of_an_unfinished_bag(tmp_path: Path, storage: str) -> None:
    writer, conn = _js_writer(tmp_path / "bag", storage, max_bag_duration_s=0.1)
    raw = encode_joint_states(np.arange(600) * 1e-3, "base", np.arange(600) * 1e-6)
    for i, data in enumerate(raw):
        writer.write(conn, 10**9 + i * 10**6, data)
        if i % 100 == 99:
            writer.flush()  # killed here: no summary, no final metadata
    (tmp_path / "bag" / "metadata.yaml").unlink()
    out = _airdamper("bag", "reindex", str(tmp_path / "bag"))
    assert out.returncode == 0, out.stderr
    assert "metadata.yaml: 600 messages on 1 topics in 3 file(s)" in out.stdout
    with Reader(tmp_path / "bag") as reader:  # readable by the foreign library again, QoS kept
        assert [bytes(d) for _, _, d in reader.messages()] == raw
        (c,) = reader.connections
        assert c.ext.offered_qos_profiles == [qos()] and c.digest.startswith("RIHS01_")


def test_garbage_metadata_is_one_error_line(tmp_path: Path) -> None:
    for name, text in {
        "yaml": "rosbag2_bagfile_information: [\n  - {{ :\n\t\x00",
        "shape": "- 1\n- 2\n",
    }.items():
        bag = tmp_path / name
        bag.mkdir()
        (bag / "metadata.yaml").write_text(text)
        for verb in ("info", "play"):
            out = _airdamper("bag", verb, str(bag))
            assert out.returncode == 2 and len(out.stderr.splitlines()) == 1, (verb, out.stderr)
            assert "metadata.yaml" in out.stderr and "Traceback" not in out.stderr


def test_our_bags_carry_rosbag2_jazzy_fields(tmp_path: Path) -> None:
    import sqlite3

    import mcap.reader

    for storage in ("mcap", "sqlite3"):
        writer, conn = _js_writer(tmp_path / storage, storage)
        writer.write(conn, 10**9, encode_joint_states([1.0], "base", [0.0])[0])
        writer.close()
        assert 'ros_distro: "jazzy"' in (tmp_path / storage / "metadata.yaml").read_text()
        assert not (tmp_path / storage / ".airdamper_reserve").exists()
    _, rihs01 = message_definition(JS)
    with (tmp_path / "mcap" / "mcap_0.mcap").open("rb") as f:
        reader = mcap.reader.make_reader(f)
        (channel,) = reader.get_summary().channels.values()
        assert (
            channel.metadata["topic_type_hash"] == rihs01
            and "reliability" in channel.metadata["offered_qos_profiles"]
        )
        (meta,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert 'ros_distro: "jazzy"' in meta.metadata["serialized_metadata"]
    db = sqlite3.connect(tmp_path / "sqlite3" / "sqlite3_0.db3")
    assert db.execute("SELECT ros_distro FROM schema").fetchone() == ("jazzy",)
    assert db.execute("SELECT type_description_hash FROM topics").fetchone() == (rihs01,)


# -- disk full on a real (small) tmpfs ---------------------------------------------------------------------


@pytest.fixture
def small_tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A 1 MiB tmpfs mounted for this test (root needed; unmounted at teardown)."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mount = tmp_path / "tmpfs"
    mount.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)], check=True)
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_disk_full_keeps_what_was_written_readable(small_tmpfs: Path, storage: str) -> None:
    from airdamper_rig.bag.writer import RESERVE_BYTES, DiskFullBagError

    writer, conn = _js_writer(small_tmpfs / "bag", storage)
    flushed = 0  # messages of the flushes that went through
    with pytest.raises(DiskFullBagError) as failure:
        for i in range(10**6):
            writer.write(conn, 10**9 + i * 10**6, encode_joint_states([i * 1e-3], "base", [float(i)])[0])
            if i % 500 == 499:
                writer.flush()
                flushed = i + 1
    kept = writer.message_count
    text = str(failure.value)
    assert (
        text.startswith("disk full") and "\n" not in text and f"all {flushed} messages written before" in text
    )
    assert kept > flushed > 5000, (kept, flushed)  # all of it, and what fit of the failing write
    data_bytes = sum(
        p.stat().st_size for p in (small_tmpfs / "bag").iterdir() if p.suffix in {".mcap", ".db3"}
    )
    assert data_bytes > 0.9 * (2**20 - RESERVE_BYTES), data_bytes  # the disk was filled, not given up early
    writer.write(conn, 10**10, encode_joint_states([1.0], "base", [1.0])[0])
    writer.flush()  # it stays stopped: nothing more is written
    assert writer.message_count == kept
    writer.close()
    positions = decode_joint_states([d for _, _, d in _read_all(small_tmpfs / "bag")]).position
    assert np.array_equal(positions, np.arange(kept))  # everything that fit, in order, nothing else
    info = bag_info(small_tmpfs / "bag")
    assert info.message_count == kept and not info.warnings  # metadata.yaml is up to date
