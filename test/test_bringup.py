"""Bring-up without the whole graph: graph spec, parameter files, the launch file, process supervision.

Supervision is exercised with real child processes (a Python child that itself forks a grandchild), so the
process-group handling, restart policy and log prefixing are tested for real; the whole graph is in
test_bringup_graph.py.
"""

from __future__ import annotations

import importlib.util
import io
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from conftest import REPO, wait_until

from airdamper_rig.bringup.ament import ExecutableNotFoundError, resolve_executable
from airdamper_rig.bringup.graph import (
    CONTAINER_EXECUTABLES,
    SIM_BOARDS,
    Graph,
    GraphError,
    default_params_files,
    graph_nodes,
    merge_parameters,
    node_command,
)
from airdamper_rig.bringup.parameter_memory import ParameterMemory, changed_parameters
from airdamper_rig.bringup.supervisor import ManagedProcess, RestartPolicy, Supervisor, stop_all

EXPECTED_NODES = [
    "cam_motor",
    "lvdt_base",
    "lvdt_sprung",
    "pressure_controller",
    "transmissibility_estimator",
]


def test_graph_nodes_per_contract() -> None:
    assert [n.name for n in graph_nodes(sim=False)] == EXPECTED_NODES
    sim = graph_nodes(sim=True)
    assert [n.name for n in sim] == ["sim_plant", *EXPECTED_NODES]
    by_name = {n.name: n for n in sim}
    for lvdt in ("lvdt_base", "lvdt_sprung"):
        assert by_name[lvdt].executable == "lvdt_publisher"
        assert f"__node:={lvdt}" in by_name[lvdt].extra_args
    setup_text = (REPO / "setup.py").read_text()
    for spec in sim:
        assert f'"{spec.executable}"' in setup_text


def test_params_files_order_and_sim_devices(tmp_path: Path) -> None:
    assert [p.name for p in default_params_files(False)] == ["rig.yaml"]
    assert [p.name for p in default_params_files(True)] == ["rig.yaml", "sim.yaml"]
    extra = tmp_path / "mine.yaml"
    extra.write_text("cam_motor:\n  ros__parameters:\n    max_excitation_hz: 5.0\n")
    graph = Graph(
        tmp_path / "run",
        sim=True,
        params_files=[extra],
        overrides={"sim_plant": {"real_time_factor": 2.0}},
    )
    assert [p.name for p in graph.params_files] == ["rig.yaml", "sim.yaml", "mine.yaml", "graph.yaml"]
    generated = yaml.safe_load(graph.params_files[-1].read_text())
    devices = tmp_path / "run" / "devices"
    assert generated["sim_plant"]["ros__parameters"] == {"device_dir": str(devices), "real_time_factor": 2.0}
    for node, board in SIM_BOARDS.items():
        assert generated[node]["ros__parameters"]["port"] == str(devices / board)
    argv, env = node_command(graph.nodes[2], graph.params_files)
    assert argv[-8:] == [a for p in graph.params_files for a in ("--params-file", str(p))]
    assert "__node:=lvdt_base" in argv and env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    assert graph.process("lvdt_base").log_path == tmp_path / "run" / "logs" / "lvdt_base.log"


def test_graph_rejects_bad_input(tmp_path: Path) -> None:
    with pytest.raises(GraphError, match=r"params file not found: .*nope\.yaml"):
        Graph(tmp_path, sim=True, params_files=[tmp_path / "nope.yaml"])
    with pytest.raises(GraphError, match="not in the graph: sim_plant"):
        Graph(tmp_path, sim=False, overrides={"sim_plant": {"real_time_factor": 1.0}})
    assert merge_parameters({"a": {"x": 1, "y": 2}}, {"a": {"y": 3}, "b": {"z": 4}}) == {
        "a": {"x": 1, "y": 3},
        "b": {"z": 4},
    }


def test_resolution_order(tmp_path: Path) -> None:
    venv = resolve_executable("cam_motor", environ={})
    assert venv.source == "venv" and venv.argv == (str(Path(sys.executable).parent / "cam_motor"),)
    prefix = tmp_path / "install"
    lib = prefix / "lib" / "airdamper_rig"
    lib.mkdir(parents=True)
    exe = lib / "cam_motor"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    site = prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    site.mkdir(parents=True)
    found = resolve_executable("cam_motor", environ={"AMENT_PREFIX_PATH": f"/nonexistent:{prefix}"})
    assert found.argv == (str(exe),) and found.source == f"ament:{prefix}"
    assert found.environment({"PYTHONPATH": "/x"})["PYTHONPATH"] == f"{site}{os.pathsep}/x"
    with pytest.raises(ExecutableNotFoundError, match=r"no executable 'nope'.*known: .*cam_motor"):
        resolve_executable("nope", environ={})
    with pytest.raises(ExecutableNotFoundError, match="plain name"):
        resolve_executable("../cam_motor", environ={})


def _load_launch_file():
    spec = importlib.util.spec_from_file_location("rig_launch", REPO / "launch" / "rig.launch.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_launch_file_compiles_and_names_the_same_graph(tmp_path: Path) -> None:
    source = (REPO / "launch" / "rig.launch.py").read_text()
    compile(source, "rig.launch.py", "exec")
    assert "def generate_launch_description" in source
    launch = _load_launch_file()
    for sim in (False, True):
        actions = launch.node_arguments(sim, params_file="/x/extra.yaml", device_dir=str(tmp_path))
        assert [a["name"] for a in actions] == [n.name for n in graph_nodes(sim)]
        assert [a["executable"] for a in actions] == [n.executable for n in graph_nodes(sim)]
        for action in actions:
            names = [Path(p).name for p in action["parameters"] if isinstance(p, str)]
            assert names == [p.name for p in default_params_files(sim)] + ["extra.yaml"]
            assert action["package"] == "airdamper_rig" and action["ros_arguments"] == []
    sim_actions = {a["name"]: a for a in launch.node_arguments(True, device_dir=str(tmp_path))}
    assert sim_actions["lvdt_sprung"]["parameters"][-1] == {"port": str(tmp_path / "lvdt_sprung")}
    assert sim_actions["sim_plant"]["parameters"][-1] == {"device_dir": str(tmp_path)}


# --- supervision with real processes ------------------------------------------------------------------------

# a child that starts a grandchild in its own process group, prints, and runs until signalled
CHILD = (
    "import subprocess, sys, time\n"
    "g = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)'])\n"
    "print('grandchild', g.pid, flush=True)\n"
    "print('hello from child', flush=True)\n"
    "time.sleep(600)\n"
)


def _child(tmp_path: Path, name: str, code: str = CHILD, **kwargs) -> ManagedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return ManagedProcess(
        name, [sys.executable, "-c", code], env, tmp_path / "logs" / f"{name}.log", **kwargs
    )


def _log_lines(p: ManagedProcess) -> list[str]:
    return p.log_path.read_text().splitlines() if p.log_path.exists() else []


def _grandchild_pid(p: ManagedProcess) -> int:
    assert wait_until(lambda: any(x.startswith("grandchild ") for x in _log_lines(p)), 30)
    return int(next(x for x in _log_lines(p) if x.startswith("grandchild ")).split()[1])


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"


def test_stop_all_stops_whole_process_groups_and_prefixes_output(tmp_path: Path) -> None:
    out = io.StringIO()
    p = _child(tmp_path, "alpha", echo=True, echo_stream=out)
    p.start()
    grandchild = _grandchild_pid(p)
    assert wait_until(lambda: "[alpha] hello from child" in out.getvalue(), 30)
    assert os.getpgid(p.pid) == p.pid != os.getpgid(0)
    stop_all([p], grace_s=10.0)
    assert p.poll() is not None
    assert wait_until(lambda: _gone(grandchild), 10)
    assert "----- alpha start #1" in p.log_path.read_text()


def test_stop_all_kills_a_child_that_ignores_sigint(tmp_path: Path) -> None:
    code = "import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\nprint('up', flush=True)\n"
    code += "time.sleep(600)\n"
    p = _child(tmp_path, "stubborn", code)
    p.start()
    assert wait_until(lambda: "up" in _log_lines(p), 30)
    reports: list[str] = []
    stop_all([p], grace_s=1.0, report=reports.append)
    assert p.poll() == -signal.SIGKILL
    assert any("did not stop within 1 s" in r for r in reports)


# a node executable's first instants: the interpreter and its imports, then nodes/entry.py's first call
LATE_CATCHER = (
    "import time\n"
    "time.sleep(0.5)  # the start-up before any node code runs (0.1 s quiet, more under load)\n"
    "from airdamper_rig.nodes.stop_signals import catch_stop_signals, stop_requested\n"
    "catch_stop_signals()\n"
    "print('stop requested', stop_requested(), flush=True)\n"
    "raise SystemExit(0 if stop_requested() else 3)\n"
)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_before_the_node_catches_it_waits_for_its_handler(tmp_path: Path, sig: int) -> None:
    """A node executable is started with the stop signals blocked, so one sent in its first instants is
    handled by the node (exit 0) instead of killing it (exit -15, an empty log; once 1 run in a few hundred
    of test_clean_stop's 'while starting'). Any other child keeps the default and dies of it."""
    node = _child(tmp_path, "node", LATE_CATCHER, node_executable=True)
    other = _child(tmp_path, "other", LATE_CATCHER)
    for p in (node, other):
        p.start()
    time.sleep(0.2)
    for p in (node, other):
        os.kill(p.pid, sig)
    assert node.proc is not None and other.proc is not None
    assert node.proc.wait(30) == 0
    assert wait_until(lambda: "stop requested True" in _log_lines(node), 10)
    assert other.proc.wait(30) in (-sig, 1)  # killed by SIGTERM; SIGINT's KeyboardInterrupt exits 1


def test_supervisor_restarts_with_backoff_then_gives_up(tmp_path: Path) -> None:
    reports: list[str] = []
    p = _child(tmp_path, "beta")
    p.start()
    first_grandchild = _grandchild_pid(p)
    policy = RestartPolicy(limit=2, initial_backoff_s=0.2, max_backoff_s=1.0)
    supervisor = Supervisor([p], policy, reports.append)
    supervisor.start()
    try:
        first = p.pid
        os.kill(first, signal.SIGKILL)
        assert wait_until(lambda: p.pid != first and p.alive(), 30), reports
        assert "beta killed by signal 9; restarting in 0.2 s (attempt 1/2)" in reports
        assert wait_until(lambda: _gone(first_grandchild), 10), "leftover grandchild of the crashed child"
        assert wait_until(lambda: _log_lines(p).count("hello from child") == 2, 30)
        second = p.pid
        os.kill(second, signal.SIGKILL)
        assert wait_until(lambda: p.pid != second and p.alive(), 30), reports
        assert any("restarting in 0.4 s (attempt 2/2)" in r for r in reports)
        third = p.pid
        os.kill(third, signal.SIGKILL)
        assert wait_until(lambda: "beta" in supervisor.failed, 30), reports
        assert "restart limit (2) reached" in supervisor.failed["beta"]
        time.sleep(1.0)
        assert p.pid == third and not p.alive()
    finally:
        supervisor.stop()
        stop_all([p])


def test_supervisor_hands_the_restarted_process_its_new_command_line(tmp_path: Path) -> None:
    code = "import sys, time; print('args', sys.argv[1:], flush=True); time.sleep(60)"
    p = _child(tmp_path, "delta", code)
    p.start()

    def before_restart(process: ManagedProcess) -> None:
        process.argv = [*process.argv, "--params-file", "runtime.yaml"]

    supervisor = Supervisor([p], RestartPolicy(initial_backoff_s=0.1), lambda _m: None, before_restart)
    supervisor.start()
    try:
        assert wait_until(lambda: "args []" in _log_lines(p), 30)
        os.kill(p.pid, signal.SIGKILL)
        assert wait_until(lambda: "args ['--params-file', 'runtime.yaml']" in _log_lines(p), 30), _log_lines(
            p
        )
    finally:
        supervisor.stop()
        stop_all([p])


def test_parameter_memory_keeps_run_time_changes_of_graph_nodes_only(tmp_path: Path) -> None:
    from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterType, ParameterValue

    def event(node: str, new: dict[str, float], changed: dict[str, float]) -> ParameterEvent:
        def params(values: dict[str, float]) -> list[Parameter]:
            kind = ParameterType.PARAMETER_DOUBLE
            return [
                Parameter(name=k, value=ParameterValue(type=kind, double_value=v)) for k, v in values.items()
            ]

        return ParameterEvent(node=node, new_parameters=params(new), changed_parameters=params(changed))

    memory = ParameterMemory(["cam_motor", "pressure_controller"])
    for e in (
        event("/cam_motor", {"excitation_hz": 0.0}, {}),  # declared at start-up: the files' value
        event("/cam_motor", {}, {"excitation_hz": 2.0}),
        event("/cam_motor", {}, {"excitation_hz": 2.5, "ramp_hz_per_s": 4.0}),
        event("/airdamper_sweep", {}, {"use_sim_time": 1.0}),  # not a graph node
    ):
        memory.record(e.node, changed_parameters(e))
    assert memory.values("cam_motor") == {"excitation_hz": 2.5, "ramp_hz_per_s": 4.0}
    assert memory.write("pressure_controller", tmp_path) is None
    path = memory.write("cam_motor", tmp_path)
    assert yaml.safe_load(path.read_text()) == {
        "cam_motor": {"ros__parameters": {"excitation_hz": 2.5, "ramp_hz_per_s": 4.0}}
    }


def test_supervisor_does_not_restart_after_stop(tmp_path: Path) -> None:
    p = _child(tmp_path, "gamma")
    p.start()
    supervisor = Supervisor([p], RestartPolicy(initial_backoff_s=0.1), lambda _msg: None)
    supervisor.start()
    supervisor.stop()
    stop_all([p])
    time.sleep(0.5)
    assert not p.alive() and p.starts == 1


def test_children_die_with_a_killed_supervisor(tmp_path: Path) -> None:
    """PR_SET_PDEATHSIG: even a SIGKILLed supervisor leaves no node behind."""
    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux only")
    script = tmp_path / "sup.py"
    script.write_text(
        "import os, sys, time\n"
        "from pathlib import Path\n"
        "from airdamper_rig.bringup.supervisor import ManagedProcess\n"
        "p = ManagedProcess('n', [sys.executable, '-c', 'import time; time.sleep(600)'], dict(os.environ),\n"
        f"                   Path({str(tmp_path)!r}) / 'n.log')\n"
        "p.start()\n"
        "print(p.pid, flush=True)\n"
        "time.sleep(600)\n"
    )
    import subprocess

    sup = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    child = int(sup.stdout.readline())
    assert not _gone(child)
    sup.kill()
    sup.wait(10)
    assert wait_until(lambda: _gone(child), 10)


def test_echo_lines_do_not_interleave(tmp_path: Path) -> None:
    out = io.StringIO()
    lock = threading.Lock()
    code = "for i in range(200):\n    print('x' * 50, i, flush=True)\n"
    procs = [_child(tmp_path, n, code, echo=True, echo_stream=out, echo_lock=lock) for n in ("a", "b")]
    for p in procs:
        p.start()
    for p in procs:
        p.proc.wait(30)
        p.join_output(10)
    lines = out.getvalue().splitlines()
    assert len(lines) == 400
    assert all(line.startswith(("[a] xxxx", "[b] xxxx")) for line in lines)


def test_a_process_hosting_several_nodes_logs_and_reports_each(tmp_path: Path) -> None:
    """The one-process graph: per-node logs from rclpy's log lines, every report names each hosted node."""
    code = "print('[INFO] [1.5] [alpha]: hi', flush=True); print('[WARN] [2.0] [beta]: ho'); print('plain')"
    out = io.StringIO()
    p = _child(tmp_path, "graph", code, nodes=("alpha", "beta"), echo=True, echo_stream=out)
    reports: list[str] = []
    supervisor = Supervisor([p], RestartPolicy(limit=0), reports.append)
    p.start()
    supervisor.start()
    try:
        assert wait_until(lambda: "beta" in supervisor.failed and "alpha" in supervisor.failed, 30), reports
    finally:
        supervisor.stop()
    p.join_output()
    logs = tmp_path / "logs"
    alpha, beta = (
        (logs / f"{n}.log").read_text().splitlines()[1:] for n in ("alpha", "beta")
    )  # after the header
    assert alpha == ["[INFO] [1.5] [alpha]: hi"] and beta == ["[WARN] [2.0] [beta]: ho"]
    assert _log_lines(p)[1:] == [*alpha, *beta, "plain"]
    assert "[alpha] [INFO] [1.5] [alpha]: hi" in out.getvalue() and "[graph] plain" in out.getvalue()
    for node in ("alpha", "beta"):
        assert f"{node} exited with code 0; restart limit (0) reached, giving up" in reports


def test_one_process_graph_hosts_every_node_in_one_container(tmp_path: Path) -> None:
    from airdamper_rig.nodes.container import parse_nodes

    graph = Graph(tmp_path / "run", sim=True, one_process=True)
    [process] = graph.processes
    assert process.nodes == tuple(n.name for n in graph_nodes(sim=True))
    assert graph.process("lvdt_sprung") is process
    assert process.argv[1:4] == ["-m", "airdamper_rig.nodes.entry", "container"]  # signals caught first
    hosted, ros_args = parse_nodes(process.argv[4:])
    assert hosted == [(n.name, n.executable) for n in graph_nodes(sim=True)]
    assert ros_args == ["--ros-args", *[a for p in graph.params_files for a in ("--params-file", str(p))]]
    with pytest.raises(ValueError, match="EXECUTABLE one of"):
        parse_nodes(["x=toaster"])


def test_one_process_graph_keeps_the_foxglove_bridge_in_its_own_process(tmp_path: Path) -> None:
    from airdamper_rig.nodes.container import NODE_CLASSES

    assert set(NODE_CLASSES) == CONTAINER_EXECUTABLES
    graph = Graph(tmp_path / "run", sim=True, view=True, one_process=True)
    assert [(p.name, p.nodes) for p in graph.processes][1:] == [("foxglove_bridge", ("foxglove_bridge",))]
    assert graph.process("foxglove_bridge").argv != graph.process("cam_motor").argv


def test_one_process_graph_refuses_the_tls_network(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Under AIRDAMPER_NET each node listens on its own TLS port; one container process has one profile."""
    monkeypatch.setenv("AIRDAMPER_NET", str(tmp_path / "certs" / "rig"))
    with pytest.raises(GraphError, match="--one-process cannot run with AIRDAMPER_NET"):
        Graph(tmp_path / "run", sim=True, one_process=True)


def test_the_graph_runs_the_contract_node_names_in_order() -> None:
    from airdamper_rig import contract

    assert [n.name for n in graph_nodes(sim=True)] == list(contract.GRAPH_NODE_NAMES)
    assert [n.name for n in graph_nodes(sim=False)] == list(contract.RIG_NODE_NAMES)
