"""The whole graph through `airdamper up --sim`, as real processes over DDS on a random domain.

A foreign process (this test, via an rclpy probe, and `airdamper param` subprocesses) sees every node, sets
target_zeta_a and watches /damper/pressure settle to the inversion value; a refused target leaves the old one
in force; both LVDT streams flow with the contract names and increasing stamps; kill -9 of a node makes `up`
restart it; SIGINT (and SIGTERM) to `up` leaves no process and no node behind.

One graph is shared by the tests of this module, in file order; the last one stops it with SIGINT. Every test
runs twice: against the graph of one process per node, and against `up --one-process` (every node in one
process, each on its own executor thread), which must behave the same.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import CONFIG, VENV_BIN, RosProbe, random_domain_id, release_domain_id, stop_process, wait_until
from diagnostic_msgs.msg import DiagnosticArray

from airdamper_rig.bringup.graph import graph_nodes
from airdamper_rig.model.damper import plan_pressure_target
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.runfolder import board_identities

pytestmark = [pytest.mark.integration, pytest.mark.graph, pytest.mark.slow]
SIM_NODES = graph_nodes(sim=True)
MODES = {"processes": (), "one_process": ("--one-process",)}
UP_TIMEOUT_S = 180.0
REAL_TIME_FACTOR = 2.0  # a loaded 2-core machine starts six Python/DDS processes slowly


@dataclass
class UpProcess:
    proc: subprocess.Popen[bytes]
    run_dir: Path
    output: Path
    domain: int
    one_process: bool = False

    @property
    def node_processes(self) -> int:
        """How many processes host the graph's nodes."""
        return 1 if self.one_process else len(SIM_NODES)

    def text(self) -> str:
        return self.output.read_text(errors="replace")

    def pids(self) -> dict[str, list[int]]:
        """Every pid `up` reported per node (started and restarted)."""
        found: dict[str, list[int]] = {}
        pattern = r"started (\w+) \(pid (\d+)\)|(\w+) restarted \(pid (\d+)\)"
        for started, pid, restarted, new_pid in re.findall(pattern, self.text()):
            found.setdefault(started or restarted, []).append(int(pid or new_pid))
        return found

    def latest_pid(self, node: str) -> int:
        return self.pids()[node][-1]


def start_up(tmp: Path, *extra: str) -> UpProcess:
    """`airdamper up --sim`, the plant at REAL_TIME_FACTOR (no test here is about timing)."""
    output = tmp / "up.out"
    run_dir = tmp / "run"
    overlay = tmp / "faster.yaml"
    overlay.write_text(f"sim_plant:\n  ros__parameters:\n    real_time_factor: {REAL_TIME_FACTOR}\n")
    with open(output, "wb") as out:
        proc = subprocess.Popen(
            [
                str(VENV_BIN / "airdamper"),
                "up",
                "--sim",
                "--run-dir",
                str(run_dir),
                "--params",
                str(overlay),
                *extra,
            ],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=os.environ.copy(),
            start_new_session=True,
        )
    return UpProcess(proc, run_dir, output, int(os.environ["ROS_DOMAIN_ID"]), "--one-process" in extra)


def wait_graph_up(up: UpProcess) -> None:
    ok = wait_until(lambda: "graph up in" in up.text() or up.proc.poll() is not None, UP_TIMEOUT_S, 0.5)
    assert ok and "graph up in" in up.text(), f"graph did not come up:\n{up.text()[-6000:]}"


def stop_up(up: UpProcess, sig: int = signal.SIGINT, timeout_s: float = 90.0) -> int | None:
    return stop_process(up.proc, sig, timeout_s)


def our_processes(up: UpProcess) -> list[tuple[int, str]]:
    """Processes of this graph: our ROS_DOMAIN_ID in the environment and the run folder on the command line
    (every node gets run_dir/params/graph.yaml), so another test on the same domain is never counted."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            environ = (entry / "environ").read_bytes().split(b"\0")
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if f"ROS_DOMAIN_ID={up.domain}".encode() in environ and str(up.run_dir) in cmdline:
            found.append((int(entry.name), cmdline))
    return found


def kill_leftovers(up: UpProcess) -> None:
    for pid, _ in our_processes(up):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pid, signal.SIGKILL)


def airdamper(*args: str) -> subprocess.CompletedProcess[str]:
    """A CLI call with generous service timeouts (the machine may be heavily loaded)."""
    argv = [str(VENV_BIN / "airdamper"), *args]
    if args[:1] == ("param",):
        argv += ["--timeout", "60"]
    return subprocess.run(argv, capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module", params=list(MODES))
def graph(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[UpProcess, RosProbe]]:
    with pytest.MonkeyPatch.context() as mp:
        domain = random_domain_id()
        mp.setenv("ROS_DOMAIN_ID", str(domain))
        mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        mp.setenv("PYTHONUNBUFFERED", "1")
        # one graph for the module: its kill tests (4 kills; one process takes them all) need more than
        # the default 3 restarts
        up = start_up(tmp_path_factory.mktemp("graph"), "--restart-limit", "8", *MODES[request.param])
        probe = RosProbe()
        try:
            wait_graph_up(up)
            yield up, probe
        finally:
            probe.close()
            stop_up(up)
            kill_leftovers(up)
            release_domain_id(domain)


def visible(probe: RosProbe) -> set[str]:
    return {name for name, _ in probe.node.get_node_names_and_namespaces()}


def test_foreign_process_sees_every_node(graph) -> None:
    up, probe = graph
    names = [n.name for n in SIM_NODES]
    assert wait_until(lambda: set(names) <= visible(probe), 60), visible(probe)
    for name in names:
        assert (up.run_dir / "logs" / f"{name}.log").is_file()
    assert sorted(up.pids()) == sorted(names)
    for board in ("cam_motor", "lvdt_base", "lvdt_sprung", "pressure"):
        assert os.path.exists(up.run_dir / "devices" / board), board
    # the params files reached the nodes: rig.yaml's joint name, the run's own device link
    joint = airdamper("param", "get", "lvdt_sprung", "joint_name", "--hide-type")
    assert joint.returncode == 0 and joint.stdout.strip() == "sprung_mass", joint
    port = airdamper("param", "get", "lvdt_sprung", "port", "--hide-type")
    assert port.stdout.strip() == str(up.run_dir / "devices" / "lvdt_sprung"), port


def test_every_setting_of_the_config_files_is_a_parameter_its_node_declares(graph) -> None:
    """rclpy drops a params-file entry that its node never declares, silently: none may be in ours."""

    def flat(values: dict, prefix: str = "") -> Iterator[str]:  # ros2 params files nest dotted names
        for key, value in values.items():
            yield from flat(value, f"{prefix}{key}.") if isinstance(value, dict) else [prefix + key]

    sections: dict[str, set[str]] = {}
    for name in ("rig.yaml", "sim.yaml", "lvdt_1khz.yaml", "sim_stiff_rig.yaml"):
        for node, body in yaml.safe_load((CONFIG / name).read_text()).items():
            sections.setdefault(node, set()).update(flat(body["ros__parameters"]))
    shared, declared_somewhere = sections.pop("/**"), set()
    for node in (n.name for n in SIM_NODES):
        listed = airdamper("param", "list", node)
        assert listed.returncode == 0, listed
        declared = {line.strip() for line in listed.stdout.splitlines()}
        assert sections.get(node, set()) - declared == set(), node
        declared_somewhere |= declared
    assert shared - declared_somewhere == set()  # the shared geometry: by the nodes that use it


def lvdt_qos():
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)


def stamps_s(msgs) -> np.ndarray:
    return np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in msgs])


def newest_stamp_s(msgs) -> float:
    """Stamp of the newest message [s]; 0 before there is one."""
    return float(stamps_s(msgs[-1:])[0]) if msgs else 0.0


def new_run_length(msgs) -> int:
    """Messages after the first stamp that steps back (a restarted clock), 0 before there is one."""
    t = stamps_s(list(msgs))
    back = np.flatnonzero(np.diff(t) < 0)
    return len(t) - back[0] - 1 if back.size else 0


def test_both_lvdt_streams_flow_with_contract_names(graph) -> None:
    from sensor_msgs.msg import JointState

    _, probe = graph
    base = probe.collect("/lvdt/base", JointState, lvdt_qos())
    sprung = probe.collect("/lvdt/sprung", JointState, lvdt_qos())
    assert wait_until(lambda: len(base) >= 200 and len(sprung) >= 200, 120), (len(base), len(sprung))
    for msgs, joint in ((list(base), "base"), (list(sprung), "sprung_mass")):
        assert all(list(m.name) == [joint] and len(m.position) == 1 for m in msgs)
        t = stamps_s(msgs)
        assert np.all(np.diff(t) > 0), f"{joint} stamps not increasing"
        assert np.all(np.isfinite([m.position[0] for m in msgs]))


def _rig_parameters() -> tuple[RigGeometry, float, float]:
    doc = yaml.safe_load((CONFIG / "rig.yaml").read_text())
    controller = doc["pressure_controller"]["ros__parameters"]
    geometry = RigGeometry.from_mapping(doc["/**"]["ros__parameters"])
    return geometry, float(controller["pressure_min_pa"]), float(controller["pressure_max_pa"])


def test_target_zeta_a_sets_pressure_and_refusal_keeps_old(graph) -> None:
    from sensor_msgs.msg import FluidPressure

    _, probe = graph
    geometry, p_min, p_max = _rig_parameters()
    target = plan_pressure_target(geometry, 0.25, p_min, p_max)
    assert target.reachable, target.reason
    pressure = probe.collect("/damper/pressure", FluidPressure, 500)
    done = airdamper("param", "set", "pressure_controller", "target_zeta_a", "0.25")
    assert done.returncode == 0, done.stderr

    def settled() -> bool:  # every sample of the last ~5 s (100 Hz board) within 2 %: not a pass on the way
        recent = np.array([m.fluid_pressure for m in pressure[-500:]])
        return len(recent) == 500 and bool(
            np.all(np.abs(recent - target.pressure_pa) < 0.02 * target.pressure_pa)
        )

    assert wait_until(settled, 180, 0.5), (target.pressure_pa, [m.fluid_pressure for m in pressure[-5:]])
    unreachable = plan_pressure_target(geometry, 5.0, p_min, p_max)
    assert not unreachable.reachable
    refused = airdamper("param", "set", "pressure_controller", "target_zeta_a", "5.0")
    assert refused.returncode == 1 and refused.stderr.startswith("Setting parameter failed:"), refused
    kept = airdamper("param", "get", "pressure_controller", "target_zeta_a", "--hide-type")
    assert kept.stdout.strip() == "0.25"
    n = len(pressure)
    assert wait_until(lambda: len(pressure) >= n + 200, 60, 0.2)  # 2 s more of the 100 Hz board
    recent = [m.fluid_pressure for m in pressure[-20:]]
    assert abs(np.mean(recent) - target.pressure_pa) < 0.02 * target.pressure_pa


def test_kill_9_node_is_restarted(graph) -> None:
    from sensor_msgs.msg import JointState

    up, probe = graph
    victim = up.latest_pid("lvdt_sprung")
    os.kill(victim, signal.SIGKILL)
    assert wait_until(lambda: "lvdt_sprung killed by signal 9; restarting" in up.text(), 30), up.text()[
        -3000:
    ]
    assert wait_until(lambda: up.latest_pid("lvdt_sprung") != victim, 60), up.text()[-3000:]
    new_pid = up.latest_pid("lvdt_sprung")
    sprung = probe.collect("/lvdt/sprung", JointState, lvdt_qos())
    assert wait_until(lambda: len(sprung) >= 50, 120), up.text()[-3000:]
    assert Path(f"/proc/{new_pid}").exists()
    assert up.proc.poll() is None


def first_answer(probe: RosProbe, node: str, name: str, timeout_s: float = 90.0):
    """The first value of ``name`` that ``node`` answers (the killed process's endpoints may still be
    listed until its DDS lease runs out, so ask again until an answer comes)."""
    client = probe.parameter_client(f"/{node}")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if client.wait_for_services(timeout_sec=5.0):
            with contextlib.suppress(TimeoutError):
                return probe.call(client.get_parameters([name]), 3.0).values[0]
    return None


def test_restarted_nodes_come_back_with_their_run_time_parameters(graph) -> None:
    """Run-time settings survive kill -9: the restarted process starts with them (issue 14)."""
    up, probe = graph
    assert airdamper("param", "set", "cam_motor", "excitation_hz", "1.5").returncode == 0
    assert (
        airdamper("param", "get", "pressure_controller", "target_zeta_a", "--hide-type").stdout.strip()
        == "0.25"
    )
    for node, name, value in (
        ("pressure_controller", "target_zeta_a", 0.25),
        ("cam_motor", "excitation_hz", 1.5),
    ):
        victim = up.latest_pid(node)
        os.kill(victim, signal.SIGKILL)
        assert wait_until(lambda n=node, v=victim: up.latest_pid(n) != v, 60), up.text()[-3000:]
        assert f"{node}: restoring run-time parameters" in up.text()
        first = first_answer(probe, node, name)
        assert first is not None, up.text()[-3000:]
        assert first.double_value == value  # the first answer of the new process already has it
    assert airdamper("param", "set", "cam_motor", "excitation_hz", "0.0").returncode == 0


def test_sim_plant_restart_leaves_no_stamp_from_the_old_run(graph) -> None:
    """Issue 14: kill -9 of sim_plant (its /clock starts again at 0) must not put old-run or duplicated
    stamps on any topic: each stream steps back exactly once and increases strictly on both sides."""
    from sensor_msgs.msg import FluidPressure, JointState

    up, probe = graph
    streams = {
        "/lvdt/base": probe.collect("/lvdt/base", JointState, lvdt_qos()),
        "/lvdt/sprung": probe.collect("/lvdt/sprung", JointState, lvdt_qos()),
        "/cam/joint_state": probe.collect("/cam/joint_state", JointState, 500),
        "/damper/pressure": probe.collect("/damper/pressure", FluidPressure, 500),
    }
    # an old run longer than the new run collected below (a few s of plant time), so that a new-run stamp
    # above the old run's last is a leak; a kill earlier in the module restarted the plant's clock
    assert wait_until(lambda: all(newest_stamp_s(m) > 30.0 for m in streams.values()), 120, 1.0), {
        t: newest_stamp_s(m) for t, m in streams.items()
    }
    victim = up.latest_pid("sim_plant")
    os.kill(victim, signal.SIGKILL)
    assert wait_until(lambda: up.latest_pid("sim_plant") != victim, 60), up.text()[-3000:]
    # counted from the first step back: a lagging subscriber still gets hundreds of old-run messages
    # (the LVDT writers keep 2 s of history) after the kill
    assert wait_until(lambda: all(new_run_length(m) > 300 for m in streams.values()), 180, 1.0), (
        {t: new_run_length(m) for t, m in streams.items()},
        up.text()[-3000:],
    )
    for topic, messages in streams.items():
        t = stamps_s(list(messages))
        steps = np.diff(t)
        back = np.flatnonzero(steps < 0)
        assert len(back) == 1, f"{topic}: {len(back)} steps back in time"
        assert np.all(steps[steps >= 0] > 0), f"{topic}: duplicated stamps"
        new_run = t[back[0] + 1 :]
        assert new_run.max() < t[back[0]], (
            f"{topic}: a stamp after the restart is from the old run (old run ended at {t[back[0]]:.3f} s, "
            f"the new one runs {new_run[0]:.3f}-{new_run.max():.3f} s)"
        )


def _assert_nothing_left(up: UpProcess, probe: RosProbe | None) -> None:
    all_pids = [pid for pids in up.pids().values() for pid in pids]
    assert all_pids
    assert wait_until(lambda: not our_processes(up), 30), our_processes(up)
    for pid in all_pids:
        assert not Path(f"/proc/{pid}").exists() or "Z" in Path(f"/proc/{pid}/stat").read_text().split()[2]
    if probe is not None:
        names = {n.name for n in SIM_NODES}
        # every process is gone (checked above); a node whose last discovery message was lost stays visible
        # until its DDS participant lease (20 s in Fast DDS) runs out, so allow two leases on a loaded machine
        if not wait_until(lambda: not names & visible(probe), 60):
            # the module's long-lived probe kept one such node for over 60 s once (a fresh-clone run, every
            # process gone): a new participant discovers only live ones
            left = names & fresh_view(up.domain)
            assert not left, f"{left} seen by a new participant; the probe saw {names & visible(probe)}"


NET_PROBE = Path(__file__).with_name("net_probe.py")


def fresh_view(domain: int, seconds: float = 5.0) -> set[str]:
    """Node names a new DDS participant on ``domain`` discovers within ``seconds`` (net_probe.py, a process of
    its own; its zeta_a argument is rig.yaml's, set only if a pressure_controller were still there)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    argv = [str(VENV_BIN / "python"), str(NET_PROBE), str(seconds), "0.33"]
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=60, check=True)
    return set(json.loads(proc.stdout.strip().splitlines()[-1])["nodes"])


def test_sigint_leaves_no_process_and_no_node(graph) -> None:
    up, probe = graph
    assert up.proc.poll() is None
    heard = probe.collect("/diagnostics", DiagnosticArray)  # the boards have answered (for run.json)
    assert wait_until(
        lambda: "lvdt_sprung" in board_identities([s for m in list(heard) for s in m.status]), 30
    )
    assert len(our_processes(up)) >= up.node_processes, our_processes(up)  # the check below can see them
    code = stop_up(up, signal.SIGINT)
    assert code == 0, up.text()[-3000:]
    assert "stopping the graph" in up.text() and "stopped; logs in" in up.text()
    _assert_nothing_left(up, probe)
    # run.json says what the graph was: its params files (copied), each node's port and board, the end
    record = json.loads((up.run_dir / "run.json").read_text())
    assert record["command"][1:3] == ["up", "--sim"] and record["ended"] and record["exit_status"] == 0
    assert [Path(f["source"]).name for f in record["params_files"]][:3] == [
        "rig.yaml",
        "sim.yaml",
        "faster.yaml",
    ]
    assert all((up.run_dir / f["copy"]).is_file() for f in record["params_files"])
    sprung = record["boards"]["lvdt_sprung"]
    assert sprung["port"] == str(up.run_dir / "devices" / "lvdt_sprung") and sprung["kind"] == "lvdt", sprung


@pytest.mark.parametrize("mode", list(MODES))
def test_sigterm_stops_a_fresh_graph_cleanly(ros_domain, ros_probe, tmp_path: Path, mode: str) -> None:
    up = start_up(tmp_path, "--quiet", *MODES[mode])
    try:
        wait_graph_up(up)
        assert stop_up(up, signal.SIGTERM) == 0, up.text()[-3000:]
        _assert_nothing_left(up, ros_probe)
    finally:
        stop_up(up)
        kill_leftovers(up)


def test_up_reports_bad_params_file_without_traceback(ros_domain, tmp_path: Path) -> None:
    done = subprocess.run(
        [str(VENV_BIN / "airdamper"), "up", "--sim", "--run-dir", str(tmp_path), "--params", "/nope/x.yaml"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "params file not found: /nope/x.yaml" in done.stderr and "Traceback" not in done.stderr
