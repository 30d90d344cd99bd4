"""Record bags/sim_sweep: a short simulated sweep, cut down to the replay topics, zstd-compressed (< 2 MB).

    .venv/bin/python bags/make_sample_bag.py --manual             # `airdamper up --sim`, cam stepped by hand
    .venv/bin/python bags/make_sample_bag.py                      # runs `airdamper sweep --sim` instead
    .venv/bin/python bags/make_sample_bag.py --from-run runs/X    # reuse a finished sweep run (runs/X/bag)

The raw run bag has every topic; this copies /lvdt/base, /lvdt/sprung, /cam/joint_state and
/damper/pressure, /damper/zeta_a, /damper/k (the operating point the live estimator used) and the
estimator's points and dwell records (CDR bytes, QoS and definitions unchanged) into bags/sim_sweep (zstd
level 19 chunks), then replays it and prints the replayed points next to the live estimator's
(/transmissibility/point or the sweep's curve.csv). On a loaded machine the sim drops LVDT samples and
dwell points may not converge: record on a quiet machine.
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from airdamper_rig.bag.replay import REQUIRED_TOPICS, recorded_points  # noqa: E402

TARGET = REPO / "bags" / "sim_sweep"
MAX_BYTES = 2_000_000
# the operating point as the live estimator saw it: its settle prediction uses k and zeta_a
SAMPLE_TOPICS = {
    *REQUIRED_TOPICS,
    "/cam/joint_state",
    "/damper/pressure",
    "/damper/zeta_a",
    "/damper/k",
    "/transmissibility/point",
    "/transmissibility/dwell",
}


def run_sweep(out: Path, lambdas: str) -> Path:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 101)))
    cmd = [
        str(REPO / ".venv" / "bin" / "airdamper"),
        "sweep",
        "--sim",
        "--lambda",
        lambdas,
        "--out",
        str(out),
    ]
    print("running:", " ".join(cmd), file=sys.stderr)
    done = subprocess.run(cmd, env=env, timeout=1800, check=False)
    if done.returncode != 0:
        raise SystemExit(f"make_sample_bag: the sweep failed (exit {done.returncode}); nothing written")
    return out


def _cli(*args: str, env: dict[str, str], check: bool = True) -> subprocess.CompletedProcess:
    cmd = [str(REPO / ".venv" / "bin" / "airdamper"), *args]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120, check=False)
    if check and done.returncode != 0:
        raise SystemExit(f"make_sample_bag: {' '.join(args)} failed: {done.stderr.strip()}")
    return done


def run_manual(out: Path, lambdas: str, dwell_s: float) -> Path:
    """Without the sweep: `airdamper up --sim`, a recorder, and the cam stepped by `airdamper param set`."""
    from airdamper_rig.bag.replay import OPTIONAL_TOPICS
    from airdamper_rig.model.geometry import RigGeometry

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 101)))
    out.mkdir(parents=True)
    exe = str(REPO / ".venv" / "bin" / "airdamper")
    up = subprocess.Popen([exe, "up", "--sim", "--quiet", "--run-dir", str(out / "graph")], env=env)
    recorder = None
    try:
        deadline = time.monotonic() + 120
        while _cli("param", "get", "cam_motor", "excitation_hz", env=env, check=False).returncode != 0:
            if time.monotonic() > deadline or up.poll() is not None:
                raise SystemExit("make_sample_bag: the simulated graph did not come up")
            time.sleep(2)
        topics = [*REQUIRED_TOPICS, *OPTIONAL_TOPICS, "/transmissibility/point"]
        recorder = subprocess.Popen(
            [exe, "bag", "record", "-o", str(out / "bag"), "--use-sim-time", *topics], env=env
        )
        time.sleep(5)
        f_n = RigGeometry().natural_frequency_hz
        for lam in (float(v) for v in lambdas.split(",")):
            print(f"lambda {lam}: excitation {lam * f_n:.4f} Hz for {dwell_s} s", file=sys.stderr)
            _cli("param", "set", "cam_motor", "excitation_hz", f"{lam * f_n:.6f}", env=env)
            time.sleep(dwell_s)
        _cli("param", "set", "cam_motor", "excitation_hz", "0.0", env=env)
        time.sleep(2)
    finally:
        for proc in (recorder, up):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(60)
                except subprocess.TimeoutExpired:
                    proc.kill()
    return out


def copy_topics(src: Path, dst: Path, topics: set[str]) -> int:
    """Copy ``topics`` of bag ``src`` into a new zstd-chunked MCAP bag ``dst`` (the project's writer, as
    rosbag2 Jazzy writes bags); returns messages copied."""
    from airdamper_rig.bag.reader import Bag
    from airdamper_rig.bag.writer import BagWriter

    n = 0
    with (
        Bag(src) as bag,
        BagWriter(dst, storage="mcap", chunk_compression="zstd", compression_level=19) as writer,
    ):
        ours = {
            name: writer.add_topic(
                name,
                c.msgtype,
                msgdef=c.msgdef.data,
                rihs01=c.digest,
                offered_qos_profiles=c.ext.offered_qos_profiles,
            )
            for name, c in sorted(bag.connections.items())
            if name in topics
        }
        for c, t, data in bag.messages(list(ours)):
            writer.write(ours[c.topic], t, data)
            n += 1
            if n % 20000 == 0:
                writer.flush()  # ~1 MB chunks
    return n


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from-run", type=Path, help="a finished `airdamper sweep` run folder")
    parser.add_argument("--lambda", dest="lambdas", default="1.0,1.25", help="frequency ratios to sweep")
    parser.add_argument("--out", type=Path, default=TARGET, help=f"bag to create (default {TARGET})")
    parser.add_argument(
        "--manual", action="store_true", help="step the cam by hand instead of `airdamper sweep`"
    )
    parser.add_argument("--dwell-s", type=float, default=40.0, help="--manual: seconds per frequency")
    parser.add_argument(
        "--run-dir", type=Path, default=None, help="keep the raw run here (default: temporary)"
    )
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="sample_bag_") as tmp:
        if args.from_run:
            run = args.from_run
        elif args.manual:
            run = run_manual(args.run_dir or Path(tmp) / "run", args.lambdas, args.dwell_s)
        else:
            run = run_sweep(args.run_dir or Path(tmp) / "run", args.lambdas)
        if args.out.exists():
            shutil.rmtree(args.out)
        n = copy_topics(run / "bag", args.out, SAMPLE_TOPICS)
        size = sum(p.stat().st_size for p in args.out.iterdir())
        print(f"{args.out}: {n} messages, {size / 1e6:.2f} MB", file=sys.stderr)
        from airdamper_rig.bag.replay import replay_bag
        from airdamper_rig.estimation.curve import read_curve_csv

        points = replay_bag(args.out, Path(tmp) / "replay")
        live = (
            read_curve_csv(run / "curve.csv")
            if (run / "curve.csv").exists()
            else recorded_points(run / "bag")
        )
        for p in points:
            match = min(live, key=lambda r: abs(r["frequency_hz"] - p.frequency_hz), default=None)
            live_mt1 = f"{match['mt1']:.6g}" if match else "-"
            print(f"f={p.frequency_hz:.4f} Hz  replay mt1={p.mt1:.6g}  live mt1={live_mt1}", file=sys.stderr)
        if size > MAX_BYTES:
            print(f"warning: {size} bytes > {MAX_BYTES}: sweep fewer or shorter points", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
