"""Bag benchmarks: offline replay throughput (LVDT samples/s) and the highest loss-free record rate.

Replay: a synthetic stepped-sine sweep bag (both storages), timed for decoding alone (MCAP bulk path and
the generic rosbags reader) and for the whole replay (decode + estimator pipeline, curve not plotted).
Record: a real ``bag_recorder`` process and an in-process rclpy publisher (reliable, depth 1000) on one
topic per rate, 3 s each; the bag's count per topic against what was published.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RATES_HZ = (500, 1000, 2000, 4000, 8000)
RECORD_S = 3.0


def _best(fn, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def replay_throughput(root: Path) -> list[dict]:
    from airdamper_rig.bag.replay import load_streams, run_pipeline
    from airdamper_rig.bag.synthetic import write_sweep_bag
    from airdamper_rig.estimation.pipeline import EstimatorConfig

    rows = []
    freqs = [1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0]
    for storage in ("mcap", "sqlite3"):
        bag = root / f"sweep_{storage}"
        write_sweep_bag(bag, storage=storage, frequencies_hz=freqs, dwell_s=[40.0] * len(freqs), cam=True)
        n = load_streams(bag).n_samples
        config = EstimatorConfig(natural_frequency_hz=2.478)
        t_fast = _best(lambda b=bag: load_streams(b))
        t_generic = _best(lambda b=bag: load_streams(b, fast=False), repeats=1)
        t_full = _best(lambda b=bag, c=config: run_pipeline(load_streams(b), c), repeats=1)
        rows.append(
            {
                "storage": storage,
                "samples": n,
                "bag_mb": round(sum(p.stat().st_size for p in bag.iterdir()) / 1e6, 1),
                "decode_samples_per_s": round(n / t_fast),
                "decode_generic_samples_per_s": round(n / t_generic),
                "replay_samples_per_s": round(n / t_full),
            }
        )
    return rows


def record_rates(root: Path) -> list[dict]:
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from airdamper_rig.bag.reader import bag_info

    env = dict(os.environ, ROS_DOMAIN_ID=str(random.SystemRandom().randint(120, 200)))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.update(env)
    bag = root / "record"
    recorder = subprocess.Popen(
        [str(Path(sys.executable).parent / "bag_recorder"), "--ros-args", "-p", f"output:={bag}",
         "-p", "all_topics:=true"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("bench_publisher", context=context)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {rate: node.create_publisher(JointState, f"/bench/r{rate}", qos) for rate in RATES_HZ}
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not all(p.get_subscription_count() for p in pubs.values()):
        time.sleep(0.1)
    sent: dict[int, tuple[int, float]] = {}
    for rate, pub in pubs.items():
        n_total, t0, i = int(rate * RECORD_S), time.monotonic(), 0
        while i < n_total:  # paced in 5 ms slots so high rates are reachable from Python
            due = min(n_total, int((time.monotonic() - t0) * rate) + 1)
            while i < due:
                pub.publish(JointState(name=["base"], position=[float(i)]))
                i += 1
            time.sleep(0.005)
        sent[rate] = (n_total, n_total / (time.monotonic() - t0))
        time.sleep(1.0)
    time.sleep(1.0)
    recorder.send_signal(signal.SIGINT)
    recorder.wait(30)
    node.destroy_node()
    context.try_shutdown()
    counts = {t.name: t.count for t in bag_info(bag).topics}
    return [
        {
            "rate_hz": rate,
            "achieved_publish_hz": round(achieved),
            "published": n,
            "recorded": counts.get(f"/bench/r{rate}", 0),
            "lossless": counts.get(f"/bench/r{rate}", 0) == n,
        }
        for rate, (n, achieved) in sent.items()
    ]


def run() -> dict:
    with tempfile.TemporaryDirectory(prefix="bench_bag_") as tmp:
        replay = replay_throughput(Path(tmp))
        record = record_rates(Path(tmp))
    lossless = [r["rate_hz"] for r in record if r["lossless"]]
    lines = [
        "Replay (synthetic sweep: base + sprung LVDT at 500 Hz each, cam at 50 Hz, 8 dwells of 40 s):",
        "",
        "| storage | LVDT samples | bag MB | decode (bulk) samples/s | decode (rosbags reader) samples/s "
        "| replay incl. estimator samples/s |",
        "|---|---|---|---|---|---|",
        *(
            f"| {r['storage']} | {r['samples']} | {r['bag_mb']} | {r['decode_samples_per_s']:,} "
            f"| {r['decode_generic_samples_per_s']:,} | {r['replay_samples_per_s']:,} |"
            for r in replay
        ),
        "",
        f"Record (bag_recorder process, reliable JointState, {RECORD_S:.0f} s per rate):",
        "",
        "| rate Hz | achieved publish Hz | published | recorded | lossless |",
        "|---|---|---|---|---|",
        *(
            f"| {r['rate_hz']} | {r['achieved_publish_hz']} | {r['published']} | {r['recorded']} "
            f"| {'yes' if r['lossless'] else 'no'} |"
            for r in record
        ),
        "",
        f"Highest loss-free record rate: {max(lossless) if lossless else 'none'} Hz (of {list(RATES_HZ)}).",
    ]
    return {"replay": replay, "record": record, "markdown": "\n".join(lines)}


if __name__ == "__main__":
    print(run()["markdown"])
