"""CPU per node of the simulated graph at real-time factor 1, measured on the real processes; where it goes.

`airdamper up --sim`'s graph (bringup.Graph; ``BENCH_ONE_PROCESS=1``: `up --one-process`) runs on a private
random domain with the cam turning at lambda = 1 and the pressure loop holding target_zeta_a (what a sweep
point looks like). After SETTLE_S, the CPU time (user + system, /proc/<pid>/task/*/stat) each node process
used over WINDOW_S of wall time is read; % is of one core. Per process it is split by thread: the main thread
(the executor and every callback), the other Python threads (the serial read thread of a hardware node) and
the DDS threads (Fast DDS receive/event threads, named ``dds.*``; everything not started by Python).

Scenarios: the graph alone; with a bag recorder of every topic; with `airdamper sweep` against it (its own
client, plus the recorder it starts). Last, unless ``BENCH_ONE_PROCESS=1``, the graph alone again as
`up --one-process`. The goal (issue 10): graph <= 35 % of a core in total, with recorder and
sweep <= 50 %.

Then, for the graph alone, each process is sampled by py-spy (``py-spy record --format raw --native``,
PROFILE_RATE_HZ) for PROFILE_S, and its samples are put into categories by the frames on the stack (see
CATEGORIES): the share of each category in the Python threads' samples of that process.
"""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

QUICK = os.environ.get("BENCH_QUICK", "") == "1"  # the graph alone, shorter, no profile (lever by lever)
SETTLE_S = 10.0 if QUICK else 15.0
WINDOW_S = 20.0 if QUICK else 30.0
PROFILE_S = 20.0
PROFILE_RATE_HZ = 97
UP_TIMEOUT_S = 180.0
CLOCK_TICKS_S = os.sysconf("SC_CLK_TCK")
PY_SPY = Path(sys.executable).parent / "py-spy"

# (category, (function, file) needles): a sample goes to the category of the first frame of its stack (leaf
# first) that a needle matches: the frame's function contains the needle's function part and its file the file
# part (py-spy raw frames are "function (file:line)", file a full path; native ones name a library). The entry
# frames (ROOT_FRAMES) match nothing.
ROOT_FRAMES = {"<module>", "main", "spin", "spin_nodes", "_run_module_as_main", "_run_code", "_run", "run"}
CATEGORIES: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    ("serial: parse + clock mapping", (("feed", "devices/protocol.py"), ("", "devices/clock_mapping.py"))),
    ("serial: read syscall + pyserial", (("", "serialposix.py"), ("", "serialutil.py"))),
    ("/clock: TimeSource + tick clock", (("", "rclpy/time_source.py"), ("", "nodes/rclpy_adapter.py"))),
    (
        "diagnostics",
        (
            ("publish", "nodes/diagnostics.py"),
            ("set", "nodes/diagnostics.py"),
            ("health", "nodes/board_node"),
        ),
    ),
    ("parameter services/events", (("", "rclpy/parameter_service.py"), ("_set_parameters", "rclpy/node.py"))),
    ("publish (rclpy -> DDS)", (("publish", "rclpy/publisher.py"),)),
    (
        "plant + emulators (sim)",
        (("", "airdamper_rig/sim/"), ("", "airdamper_rig/model/"), ("", "emulators.py")),
    ),
    ("estimator pipeline + decode", (("", "airdamper_rig/estimation/"), ("", "airdamper_rig/bag/"))),
    ("serial read thread (driver, Python)", (("", "devices/driver.py"),)),
    (
        "node callbacks (Python)",
        (("", "airdamper_rig/nodes/"), ("", "airdamper_rig/control/"), ("", "airdamper_rig/devices/")),
    ),
    ("rclpy Python executor (wait set, dispatch)", (("", "rclpy/executors.py"), ("", "rclpy/task.py"))),
    (
        "DDS / rmw (native, in Python threads)",
        (("", "fastrtps"), ("", "fastdds"), ("", "librmw"), ("", "librcl")),
    ),
    ("rclpy C extension (wait, take, convert, publish)", (("", "_rclpy_pybind11"),)),
    ("thread wait / sleep (native)", (("", "libc.so"), ("", "libpthread"))),
)
WAIT_CATEGORY = "thread wait / sleep (native)"
ONE_PROCESS_SCENARIO = "graph, `--one-process`"  # the full run measures the one-process graph alone too


# ---- CPU from /proc ----------------------------------------------------------------------------------------
def _ticks(stat_text: str) -> int:
    fields = stat_text.rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])


def thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds of a process by thread kind: main, python (other Python threads), dds (the rest)."""
    kinds = {"main": 0.0, "python": 0.0, "dds": 0.0}
    task_dir = Path(f"/proc/{pid}/task")
    for task in task_dir.iterdir():
        try:
            stat = (task / "stat").read_text()
            comm = (task / "comm").read_text().strip()
        except OSError:
            continue
        kind = (
            "main"
            if task.name == str(pid)
            else "dds"
            if comm.startswith(("dds.", "rcl", "ros"))
            else "python"
        )
        kinds[kind] += _ticks(stat) / CLOCK_TICKS_S
    return kinds


def cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used (all its threads, also those that ended)."""
    return _ticks(Path(f"/proc/{pid}/stat").read_text()) / CLOCK_TICKS_S


def measure(pids: dict[str, int], window_s: float) -> tuple[dict[str, float], dict[str, dict[str, float]]]:
    """% of one core per process over ``window_s`` of wall time, and the same split by thread kind."""
    start = {name: (cpu_s(pid), thread_cpu_s(pid)) for name, pid in pids.items()}
    t0 = time.monotonic()
    time.sleep(window_s)
    wall = time.monotonic() - t0
    total: dict[str, float] = {}
    threads: dict[str, dict[str, float]] = {}
    for name, pid in pids.items():
        try:
            now_total, now_threads = cpu_s(pid), thread_cpu_s(pid)
        except OSError:  # the process is gone (a crash): report what it used until then as nothing known
            continue
        total[name] = 100.0 * (now_total - start[name][0]) / wall
        threads[name] = {k: 100.0 * (v - start[name][1][k]) / wall for k, v in now_threads.items()}
    return total, threads


# ---- py-spy ------------------------------------------------------------------------------------------------
def categorize(stack: str) -> str:
    for frame in reversed(stack.split(";")):  # leaf first
        function, _, file = frame.partition(" (")
        if function in ROOT_FRAMES:
            continue
        for category, needles in CATEGORIES:
            if any(f in function and path in file for f, path in needles):
                return category
    return "other"


def profile(pids: dict[str, int], seconds: float, out_dir: Path) -> dict[str, dict[str, float]] | str:
    """% of each process's sampled Python-thread stacks per category, or why there is no profile."""
    if not PY_SPY.exists() and shutil.which("py-spy") is None:
        return "py-spy not installed (requirements.lock pins it)"
    exe = str(PY_SPY if PY_SPY.exists() else shutil.which("py-spy"))
    procs = {}
    for name, pid in pids.items():
        raw = out_dir / f"{name}.txt"
        argv = [
            exe,
            "record",
            "--pid",
            str(pid),
            "--duration",
            str(int(seconds)),
            "--rate",
            str(PROFILE_RATE_HZ),
        ]
        argv += ["--format", "raw", "--native", "--output", str(raw)]
        procs[name] = (subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE), raw)
    result: dict[str, dict[str, float]] = {}
    errors = []
    for name, (proc, raw) in procs.items():
        _, err = proc.communicate(timeout=seconds + 60)
        if proc.returncode != 0 or not raw.exists():
            errors.append(f"{name}: {err.decode(errors='replace').strip().splitlines()[-1:]}")
            continue
        counts: Counter[str] = Counter()
        for line in raw.read_text().splitlines():
            stack, _, n = line.rpartition(" ")
            if stack and n.isdigit():
                counts[categorize(stack)] += int(n)
        busy = {c: n for c, n in counts.items() if c != WAIT_CATEGORY}  # a blocked thread is not CPU
        total = sum(busy.values()) or 1
        result[name] = {c: 100.0 * n / total for c, n in busy.items()}
    if errors and not result:
        return "py-spy failed: " + "; ".join(errors)
    return result


# ---- scenarios ---------------------------------------------------------------------------------------------
def _excite(probe: Any, geometry_hz: float) -> None:
    for node, values in (
        ("/pressure_controller", {"target_zeta_a": 0.33}),
        ("/cam_motor", {"excitation_hz": geometry_hz}),
    ):
        reasons = probe.set_parameters(node, values, timeout_s=60.0)
        if any(reasons):
            raise RuntimeError(f"{node} refused {values}: {reasons}")


def _graph_alone(graph: Any) -> tuple[dict[str, int], dict[str, float], dict[str, dict[str, float]]]:
    """(pids, % of a core per process, per process and thread kind) of a graph that has come up, excited
    as a sweep point and settled."""
    from airdamper_rig.model.geometry import RigGeometry
    from airdamper_rig.rosclient import RosClient

    graph.wait_until_up(UP_TIMEOUT_S)
    pids = {p.name: p.pid for p in graph.processes if p.pid is not None}
    with RosClient(f"bench_graph_cpu_{os.getpid()}") as probe:
        _excite(probe, RigGeometry().natural_frequency_hz)
    time.sleep(SETTLE_S)
    cpu, threads = measure(pids, WINDOW_S)
    return pids, cpu, threads


def _recorder(run_dir: Path) -> subprocess.Popen[bytes]:
    from airdamper_rig.bringup.ament import resolve_executable

    recorder = resolve_executable("bag_recorder")
    argv = [*recorder.argv, "--ros-args", "-r", "__node:=bench_recorder", "-p", f"output:={run_dir / 'bag'}"]
    argv += ["-p", "all_topics:=true", "-p", "use_sim_time:=true"]
    log = open(run_dir / "recorder.log", "wb")  # noqa: SIM115 - lives as long as the recorder
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=recorder.environment())


def _sweep(run_dir: Path) -> subprocess.Popen[bytes]:
    """`airdamper sweep` against the running graph (it records a bag too), with points enough to outlast the
    measurement."""
    from airdamper_rig.bringup.ament import resolve_executable

    airdamper = resolve_executable("airdamper")
    argv = [
        *airdamper.argv,
        "sweep",
        "--lambda",
        "0.6:1.6:0.05",
        "--zeta-a",
        "0.33",
        "--out",
        str(run_dir / "sweep"),
    ]
    log = open(run_dir / "sweep.log", "wb")  # noqa: SIM115 - lives as long as the sweep
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=airdamper.environment())


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            found += [int(c) for c in (task / "children").read_text().split()]
    return found


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def _markdown(rows: dict[str, dict[str, float]], threads: dict[str, dict[str, float]]) -> str:
    names = sorted({n for r in rows.values() for n in r}, key=lambda n: (n == "total", n))
    scenarios = list(rows)
    lines = [
        "| process | "
        + " | ".join(f"{s} [% of a core]" for s in scenarios)
        + " | graph: main / other Python / DDS threads |",
        "|---|" + "---:|" * len(scenarios) + "---|",
    ]
    for name in names:
        cells = [f"{rows[s][name]:.1f}" if name in rows[s] else "" for s in scenarios]
        split = threads.get(name)
        split_cell = f"{split['main']:.1f} / {split['python']:.1f} / {split['dds']:.1f}" if split else ""
        lines.append(
            f"| {'**total**' if name == 'total' else name} | " + " | ".join(cells) + f" | {split_cell} |"
        )
    load = os.getloadavg()
    lines.append(
        f"\nRTF 1, cam at lambda = 1, pressure held at zeta_a = 0.33; {WINDOW_S:.0f} s windows after "
        f"{SETTLE_S:.0f} s settling. Load average at the end {load[0]:.2f} on {os.cpu_count()} cores "
        "(other work on the machine inflates these numbers)."
    )
    return "\n".join(lines) + "\n"


def _profile_markdown(profiles: dict[str, dict[str, float]] | str) -> str:
    if isinstance(profiles, str):
        return f"\nNo profile: {profiles}\n"
    categories = [c for c, _ in CATEGORIES] + ["other"]
    used = [c for c in categories if any(p.get(c, 0.0) >= 0.5 for p in profiles.values())]
    names = sorted(profiles)
    lines = [
        f"\nWhere the Python threads' time goes (py-spy {PROFILE_RATE_HZ} Hz, --native, {PROFILE_S:.0f} s, "
        "graph alone; % of each process's busy samples, i.e. without those of threads blocked in a wait):\n",
        "| category | " + " | ".join(names) + " |",
        "|---|" + "---:|" * len(names),
    ]
    for c in used:
        lines.append(f"| {c} | " + " | ".join(f"{profiles[n].get(c, 0.0):.0f}" for n in names) + " |")
    return "\n".join(lines) + "\n"


def run() -> dict[str, Any]:
    os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 101))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from airdamper_rig.bringup.graph import Graph

    one_process = os.environ.get("BENCH_ONE_PROCESS", "") == "1"
    rows: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_graph_cpu_") as tmp:
        run_dir = Path(tmp)
        options = {"one_process": True} if one_process else {}
        with Graph(run_dir, report=lambda _m: None, **options) as graph:
            pids, alone, threads = _graph_alone(graph)
            rows["graph"] = {**alone, "total": sum(alone.values())}
            if QUICK:
                return {
                    "quick": True,
                    "cpu_percent_of_one_core": rows,
                    "graph_cpu_by_thread_kind": threads,
                    "markdown": _markdown(rows, threads),
                }
            profile_dir = run_dir / "profiles"
            profile_dir.mkdir()
            profiles = profile(pids, PROFILE_S, profile_dir)
            recorder = _recorder(run_dir)
            try:
                time.sleep(SETTLE_S)
                with_recorder, _ = measure({**pids, "bag_recorder": recorder.pid}, WINDOW_S)
            finally:
                _stop(recorder)
            rows["graph + recorder"] = {**with_recorder, "total": sum(with_recorder.values())}
            sweep = _sweep(run_dir)
            try:
                time.sleep(SETTLE_S)
                extra = {"sweep": sweep.pid, **{f"sweep child {c}": c for c in _children(sweep.pid)}}
                with_sweep, _ = measure({**pids, **extra}, WINDOW_S)
            finally:
                _stop(sweep)
            rows["graph + sweep (+ its recorder)"] = {**with_sweep, "total": sum(with_sweep.values())}
        if not one_process:
            with Graph(run_dir / "one_process", report=lambda _m: None, one_process=True) as graph:
                _, alone, _ = _graph_alone(graph)
            rows[ONE_PROCESS_SCENARIO] = {**alone, "total": sum(alone.values())}
    markdown = _markdown(rows, threads) + _profile_markdown(profiles)
    return {
        "one_process": one_process,
        "cpu_percent_of_one_core": rows,
        "graph_cpu_by_thread_kind": threads,
        "profile_percent_of_samples": profiles,
        "window_s": WINDOW_S,
        "markdown": markdown,
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2, default=str))
