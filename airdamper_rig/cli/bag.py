"""`airdamper bag record|info|play|replay|reindex`: rosbag2 bags (mcap, sqlite3), like ``ros2 bag``.

record runs the ``bag_recorder`` node in this process; play republishes the stored CDR bytes with the recorded
timing (optionally /clock); replay runs the transmissibility estimator offline and writes curve.csv/png;
reindex rebuilds metadata.yaml (and an unfinished MCAP file's index and summary) from the storage files.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from airdamper_rig.contract import NS_PER_S

ACKED_TIMEOUT_S = 10.0
"""How long `bag play` waits at the end for reliable subscribers to acknowledge every message."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bag_verb", metavar="ACTION", required=True)

    rec = sub.add_parser("record", help="record topics to a bag (the bag_recorder node)")
    rec.add_argument("topics", nargs="*", help="topics to record")
    rec.add_argument("-a", "--all", action="store_true", help="record every topic")
    rec.add_argument("-o", "--output", default="", help="bag directory to create (default rosbag2_<date>)")
    rec.add_argument("-s", "--storage", choices=("mcap", "sqlite3"), default="mcap")
    rec.add_argument("-b", "--max-bag-size", type=int, default=0, help="split at this size [bytes]")
    rec.add_argument("-d", "--max-bag-duration", type=float, default=0.0, help="split at this duration [s]")
    rec.add_argument("--use-sim-time", action="store_true", help="stamp with /clock time")

    info = sub.add_parser("info", help="topics, types, counts, duration, rates, storage")
    info.add_argument("bag", type=Path)

    play = sub.add_parser("play", help="republish a bag with its recorded timing")
    play.add_argument("bag", type=Path)
    play.add_argument("-r", "--rate", type=float, default=1.0, help="speed factor")
    play.add_argument("--clock", action="store_true", help="publish /clock (bag time)")
    play.add_argument("--clock-hz", type=float, default=100.0, help="/clock rate [Hz]")
    play.add_argument("--topics", nargs="+", default=[], help="only these topics")
    play.add_argument("-l", "--loop", action="store_true", help="play again and again")
    play.add_argument("--start-offset", type=float, default=0.0, help="skip this much bag time [s]")
    play.add_argument("--wait-s", type=float, default=1.0, help="wait for subscribers before playing [s]")

    idx = sub.add_parser("reindex", help="rebuild metadata.yaml and MCAP indexes of an unfinished bag")
    idx.add_argument("bag", type=Path)

    rep = sub.add_parser("replay", help="run the estimator offline over a bag; write curve.csv/curve.png")
    rep.add_argument("bag", type=Path)
    rep.add_argument("--out", type=Path, required=True, help="output directory")
    rep.add_argument("--params", type=Path, default=None, help="rig geometry from this parameter file (/**)")
    rep.add_argument("--natural-frequency-hz", type=float, default=None, help="default: from the geometry")
    rep.add_argument(
        "--require-points",
        action="store_true",
        help="exit 1 when no dwell gave a point (scripts notice an estimator that measured nothing)",
    )


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.bag.errors import BagError

    verb = {"record": _record, "info": _info, "play": _play, "replay": _replay, "reindex": _reindex}[
        args.bag_verb
    ]
    try:
        return verb(args)
    except (BagError, ValueError, OSError) as exc:
        print(f"airdamper bag {args.bag_verb}: error: {exc}", file=sys.stderr)
        return 2


def recorder_ros_args(args: argparse.Namespace) -> list[str]:
    """The --ros-args of the bag_recorder node for `airdamper bag record`'s options."""
    topics = ", ".join(f'"{t}"' for t in args.topics)
    params = {
        "output": f'"{args.output}"',
        "topics": f"[{topics}]",
        "all_topics": str(bool(args.all)).lower(),
        "storage": args.storage,
        "max_bag_size_bytes": str(args.max_bag_size),
        "max_bag_duration_s": repr(float(args.max_bag_duration)),
        "use_sim_time": str(bool(args.use_sim_time)).lower(),
    }
    out = ["--ros-args"]
    for name, value in params.items():
        out += ["-p", f"{name}:={value}"]
    return out


def _record(args: argparse.Namespace) -> int:
    if not args.topics and not args.all:
        raise ValueError("give topics to record or -a for all topics")
    if args.topics and args.all:
        raise ValueError("give either topics or -a, not both")
    from airdamper_rig.nodes.bag_recorder import main

    return main(["bag_recorder", *recorder_ros_args(args)])


def _warn(args: argparse.Namespace, warnings: Any) -> None:
    for line in warnings:
        print(f"airdamper bag {args.bag_verb}: warning: {line}", file=sys.stderr)


def _info(args: argparse.Namespace) -> int:
    from airdamper_rig.bag.reader import bag_info, format_info

    info = bag_info(args.bag)
    _warn(args, info.warnings)
    print(format_info(info))
    return 0


def _reindex(args: argparse.Namespace) -> int:
    from airdamper_rig.bag.reindex import reindex

    for line in reindex(args.bag):
        print(line)
    return 0


def _play(args: argparse.Namespace) -> int:
    from airdamper_rig.bag.play import PlayOptions
    from airdamper_rig.bag.reader import open_bag

    options = PlayOptions(rate=args.rate, start_offset_s=args.start_offset, clock_hz=args.clock_hz)
    with open_bag(args.bag) as bag:
        _warn(args, bag.warnings)
        connections = [c for name, c in bag.connections.items() if not args.topics or name in args.topics]
        missing = sorted(set(args.topics) - {c.topic for c in connections})
        if missing:
            known = ", ".join(sorted(bag.connections))
            raise ValueError(f"topics not in bag {args.bag}: {', '.join(missing)} (the bag has: {known})")
        if not connections:
            raise ValueError(f"bag {args.bag} has no topics to play")
        return _play_loop(bag, connections, options, args)


def _play_loop(bag: Any, connections: list[Any], options: Any, args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from airdamper_rig.net.isolation import ensure_dds_isolation

    ensure_dds_isolation()
    rclpy.init(args=["bag_player"])
    node = rclpy.create_node("bag_player")
    try:
        player = _Player(node, connections, options, clock=args.clock)
        player.wait_for_subscribers(args.wait_s)
        expected = sum(c.msgcount for c in connections)
        while True:
            sent = player.play_once(bag)
            player.wait_for_delivery(ACKED_TIMEOUT_S)
            print(f"played {sent} of {expected} messages from {args.bag}", file=sys.stderr)
            if not args.loop or not rclpy.ok():
                return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


class _Player:
    """Publishers with the recorded QoS; publishes stored CDR bytes at their due wall time."""

    def __init__(self, node: Any, connections: list[Any], options: Any, *, clock: bool) -> None:
        from rosgraph_msgs.msg import Clock

        from airdamper_rig.bag.types import message_class

        self.node, self.connections, self.options = node, connections, options
        self.publishers: dict[str, Any] = {}
        for c in connections:
            if c.topic not in self.publishers:
                self.publishers[c.topic] = node.create_publisher(
                    message_class(c.msgtype), c.topic, _publisher_qos(c)
                )
        self.clock_publisher = node.create_publisher(Clock, "/clock", 10) if clock else None
        self.clock_type = Clock

    def wait_for_subscribers(self, timeout_s: float) -> None:
        """Give discovery a moment so the first messages are not lost (ros2 bag play does no better)."""
        deadline = time.monotonic() + max(timeout_s, 0.0)
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in self.publishers.values()):
                return
            time.sleep(0.05)

    def wait_for_delivery(self, timeout_s: float) -> None:
        """Wait until every reliable subscriber acknowledged what was published (or ``timeout_s`` passed):
        a player that exits at once takes its unacknowledged messages with it, and a slow subscriber on a
        loaded machine then misses the last of them."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout_s
        for publisher in self.publishers.values():
            left = max(0.0, deadline - time.monotonic())
            publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))

    def play_once(self, bag: Any) -> int:
        """Publish every message of the chosen topics, timed from the bag's first stored message."""
        import rclpy

        from airdamper_rig.bag.play import bag_time_ns, schedule

        start_ns = bag.start_ns
        t0 = time.monotonic()
        next_clock = 0.0
        sent = 0
        for due in schedule(bag.messages([c.topic for c in self.connections]), start_ns, self.options):
            while True:
                now = time.monotonic() - t0
                if self.clock_publisher is not None and next_clock <= min(now, due.wall_offset_s):
                    self._publish_clock(bag_time_ns(next_clock, start_ns, self.options))
                    next_clock += 1.0 / self.options.clock_hz
                    continue
                wait = due.wall_offset_s - now
                if self.clock_publisher is not None:
                    wait = min(wait, next_clock - now)
                if wait <= 0:
                    break
                time.sleep(wait)
            if not rclpy.ok():
                break
            if self.clock_publisher is not None:
                self._publish_clock(due.bag_time_ns)
            self.publishers[due.connection.topic].publish(due.data)
            sent += 1
        return sent

    def _publish_clock(self, ns: int) -> None:
        msg = self.clock_type()
        msg.clock.sec, msg.clock.nanosec = divmod(int(ns), NS_PER_S)
        if self.clock_publisher is not None:
            self.clock_publisher.publish(msg)


def _publisher_qos(connection: Any) -> Any:
    """The recorded publisher's reliability/durability (defaults: reliable, volatile), deep queue."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    profiles = getattr(connection.ext, "offered_qos_profiles", None) or []
    reliable, latched = True, False
    if profiles:
        reliable = profiles[0].reliability.name != "BEST_EFFORT"
        latched = profiles[0].durability.name == "TRANSIENT_LOCAL"
    return QoSProfile(
        depth=1000,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def _replay(args: argparse.Namespace) -> int:
    from airdamper_rig.bag.replay import replay_bag
    from airdamper_rig.estimation.dwell import DwellRecord, missing_points_text
    from airdamper_rig.estimation.pipeline import EstimatorConfig
    from airdamper_rig.model.geometry import RigGeometry, geometry_from_params_file

    geometry = geometry_from_params_file(args.params) if args.params else RigGeometry()
    f_n = (
        args.natural_frequency_hz if args.natural_frequency_hz is not None else geometry.natural_frequency_hz
    )
    from airdamper_rig.runfolder import utc_now, write_run_json

    started, start = utc_now(), time.perf_counter()
    dwells: list[DwellRecord] = []
    points = replay_bag(args.bag, args.out, geometry, EstimatorConfig(natural_frequency_hz=f_n), dwells)
    elapsed = time.perf_counter() - start
    write_run_json(
        args.out, started=started, ended=utc_now(), params_files=[args.params] if args.params else [],
        extra={"bag": str(Path(args.bag).resolve()), "points": len(points)},
    )  # fmt: skip
    print(
        f"{len(points)} points from {len(dwells)} dwells in {elapsed:.2f} s -> {args.out / 'curve.csv'}, "
        f"{args.out / 'dwells.csv'}, {args.out / 'curve.png'}"
    )
    lost = missing_points_text(dwells)
    if lost:
        print(lost)
    if points:
        return 0
    print(
        f"NO POINT: none of the {len(dwells)} dwell(s) gave a transmissibility point "
        f"({'see the reasons above' if dwells else 'no excitation found in the LVDT streams'})",
        file=sys.stderr,
    )
    return 1 if args.require_points else 0
