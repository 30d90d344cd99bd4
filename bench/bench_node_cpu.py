"""CPU of each hardware node against an emulated board on the wall clock (no /clock, no sim_plant).

The three hardware nodes run as real processes (``lvdt_publisher`` at 250 Hz, ``cam_motor`` at 100 Hz
turning at 2 Hz, ``pressure_controller`` at 100 Hz, its loop running on every frame), each against its
board emulator on a pty played from this process like a board would (one sample per sample period,
serviced every 4 ms). Once every node publishes, the CPU (user + system, all threads) each node process
used over WINDOW_S of wall time is read; % is of one core. Then the probe subscribes to the pressure
controller's other three topics too (each published only while someone listens), and it is measured again.
Last, the three nodes run again in one process (nodes/container.py, as `up --one-process` hosts them: each
on its own executor thread), all six /damper topics heard, against the same boards.
The goal (issue 10): <= 3 % of a core per node.
"""

from __future__ import annotations

import math
import os
import random
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

WINDOW_S = 30.0
SETTLE_S = 8.0
UP_TIMEOUT_S = 120.0


class Player:
    """Plays one board emulator in a thread: ``physics(board, t_s)`` at each sample instant (steady clock)."""

    def __init__(self, board: Any, physics: Callable[[Any, float], None]) -> None:
        self.board, self.physics = board, physics
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        t0, next_t = time.monotonic(), 0.0
        while not self._stop.is_set():
            now = time.monotonic() - t0
            self.board.service()
            while next_t <= now:
                self.physics(self.board, next_t)
                next_t += 1.0 / self.board.sample_rate_hz
            time.sleep(0.004)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.board.close()


def _tank(board: Any, t_s: float) -> None:
    """A tank that the valve fills or vents slowly around 2 bar (plausible to the safety observer)."""
    board.tank_pa = getattr(board, "tank_pa", 2.0e5) + 2.0e3 * board.valve_command / board.sample_rate_hz
    board.emit(t_s, board.tank_pa)


def board_players(d: Path) -> dict[str, Player]:
    """The three hardware nodes' boards on ptys in ``d``, played: an LVDT sine, a cam turning at the commanded
    speed, a tank the valve fills and vents (by the node they serve)."""
    from airdamper_rig.devices.emulators import CamMotorBoard, LvdtBoard, PressureBoard

    return {
        "lvdt_base": Player(
            LvdtBoard("lvdt_base", link_path=d / "lvdt_base"),
            lambda b, t: b.emit(t, 1.5e-3 * math.sin(2 * math.pi * 2.5 * t)),
        ),
        "cam_motor": Player(
            CamMotorBoard("cam_motor", link_path=d / "cam_motor"),
            lambda b, t: b.emit(
                t,
                (2 * math.pi * b.commanded_speed_hz * t) % (2 * math.pi),
                2 * math.pi * b.commanded_speed_hz,
            ),
        ),
        "pressure_controller": Player(PressureBoard("pressure", link_path=d / "pressure"), _tank),
    }


LISTENED = "pressure_controller, its six /damper topics subscribed"
ONE_PROCESS = "all three in one process (--one-process), six /damper topics subscribed"


def _subscribe(probe: Any, streams: tuple[tuple[str, type], ...]) -> dict[str, list[Any]]:
    """Subscribe the probe to each (topic, message type); returns the messages each will receive."""
    received: dict[str, list[Any]] = {topic: [] for topic, _ in streams}
    for topic, kind in streams:
        probe.subscribe(topic, kind, received[topic].append, 1000)
    return received


def _await_messages(streams: dict[str, list[Any]], log_dir: Path) -> None:
    """Wait until every stream has a message; RuntimeError naming the silent ones after UP_TIMEOUT_S."""
    deadline = time.monotonic() + UP_TIMEOUT_S
    while not all(streams.values()) and time.monotonic() < deadline:
        time.sleep(0.2)
    missing = [topic for topic, messages in streams.items() if not messages]
    if missing:
        raise RuntimeError(f"no messages on {missing} within {UP_TIMEOUT_S:.0f} s (logs in {log_dir})")


def _container(
    commands: dict[str, tuple[str, list[str]]], params_files: list[str], log_dir: Path
) -> subprocess.Popen[bytes]:
    """The nodes of ``commands`` (name -> (executable, args)) in one process, as `up --one-process` runs
    them (bringup.graph.container_command)."""
    from airdamper_rig.bringup.graph import NodeSpec, container_command

    specs = [NodeSpec(name, executable) for name, (executable, _) in commands.items()]
    argv, env = container_command(specs, [Path(f) for f in params_files])
    log = open(log_dir / "one_process.log", "wb")  # noqa: SIM115 - lives as long as the process
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env)


def run() -> dict[str, Any]:
    os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 101))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64

    from airdamper_rig.bringup.ament import config_file, resolve_executable
    from airdamper_rig.bringup.graph import write_params_file
    from airdamper_rig.rosclient import RosClient
    from bench.bench_graph_cpu import _stop, measure

    rig_yaml = str(config_file("rig.yaml"))
    with tempfile.TemporaryDirectory(prefix="bench_node_cpu_") as tmp:
        d = Path(tmp)
        players = board_players(d)
        commands = {
            "lvdt_base": ("lvdt_publisher", ["-r", "__node:=lvdt_base"]),
            "cam_motor": ("cam_motor", []),
            "pressure_controller": ("pressure_controller", []),
        }
        # node sections, after rig.yaml: rig.yaml's own node sections win over a plain `-p` (a /** value)
        bench_yaml = write_params_file(
            {
                "lvdt_base": {"port": str(d / "lvdt_base")},
                "cam_motor": {"port": str(d / "cam_motor"), "excitation_hz": 2.0},
                "pressure_controller": {"port": str(d / "pressure")},
            },
            d / "bench.yaml",
        )
        procs: dict[str, subprocess.Popen[bytes]] = {}
        try:
            for name, (exe, args) in commands.items():
                resolved = resolve_executable(exe)
                files = ["--params-file", rig_yaml, "--params-file", str(bench_yaml)]
                argv = [*resolved.argv, "--ros-args", *files, *args]
                log = open(d / f"{name}.log", "wb")  # noqa: SIM115 - lives as long as the node
                procs[name] = subprocess.Popen(
                    argv, stdout=log, stderr=subprocess.STDOUT, env=resolved.environment()
                )
            with RosClient(f"bench_node_cpu_{os.getpid()}") as probe:
                # what the estimator reads in the graph: the LVDT, the cam, and three of the /damper topics
                received = _subscribe(
                    probe,
                    (
                        ("/lvdt/base", JointState),
                        ("/cam/joint_state", JointState),
                        ("/damper/pressure", FluidPressure),
                        ("/damper/zeta_a", Float64),
                        ("/damper/k", Float64),
                    ),
                )
                _await_messages(received, d)
                time.sleep(SETTLE_S)
                counts = {t: len(m) for t, m in received.items()}
                cpu, threads = measure({n: p.pid for n, p in procs.items()}, WINDOW_S)
                rates = {t: (len(m) - counts[t]) / WINDOW_S for t, m in received.items()}
                heard = _subscribe(  # the other three, as a recorder would (each published only while heard)
                    probe,
                    (
                        ("/damper/pressure_filtered", FluidPressure),
                        ("/damper/pressure_setpoint", FluidPressure),
                        ("/damper/valve_command", Float64),
                    ),
                )
                time.sleep(SETTLE_S)
                heard_cpu, heard_threads = measure({LISTENED: procs["pressure_controller"].pid}, WINDOW_S)
                cpu.update(heard_cpu)
                threads.update(heard_threads)
                rates.update({t: len(m) / (WINDOW_S + SETTLE_S) for t, m in heard.items()})
                for proc in procs.values():
                    _stop(proc)
                procs = {ONE_PROCESS: _container(commands, [rig_yaml, str(bench_yaml)], d)}
                streams = {**received, **heard}
                for messages in streams.values():
                    messages.clear()
                _await_messages(streams, d)
                time.sleep(SETTLE_S)
                one_cpu, one_threads = measure({ONE_PROCESS: procs[ONE_PROCESS].pid}, WINDOW_S)
                cpu.update(one_cpu)
                threads.update(one_threads)
        finally:
            for proc in procs.values():
                _stop(proc)
            for player in players.values():
                player.close()
    rows = [
        "| node (wall clock, emulated board) | % of a core | main / other Python / DDS threads |",
        "|---|---:|---|",
    ]
    for name, value in cpu.items():
        t = threads[name]
        rows.append(f"| {name} | {value:.1f} | {t['main']:.1f} / {t['python']:.1f} / {t['dds']:.1f} |")
    rate_text = ", ".join(f"{t} {r:.0f} Hz" for t, r in rates.items())
    load = os.getloadavg()[0]
    markdown = "\n".join(rows) + (
        f"\n\n{WINDOW_S:.0f} s window; received by a probe during it: {rate_text}. Load average "
        f"{load:.2f} on {os.cpu_count()} cores. Goal: <= 3 % of a core per node.\n"
    )
    return {
        "cpu_percent_of_one_core": cpu,
        "by_thread_kind": threads,
        "rates_hz": rates,
        "markdown": markdown,
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2, default=str))
