"""SIGINT and SIGTERM end every node with exit code 0 and no abort message, in every state (issue 26).

The states: while starting; while a board is missing; while a TLS peer never connected (a connecting host
whose peer does not answer, and a listening host nobody connects to); mid-fill; mid-sweep; in one process
or several. Each test brings the nodes into its state through the graph of `airdamper up`
(bringup.Graph: the same processes, parameters and logs), sends the signal to every node process, waits for
each, and reads its exit code and its log: no C++ abort ("terminate called ..."), no traceback, no fatal
error.

By default each state runs in two of its (mode, signal) combinations, so `make test` covers both signals
and both modes in every state where they apply; ``AIRDAMPER_STOP_FULL=1`` runs every combination and
``AIRDAMPER_STOP_REPEATS=N`` each of them N times (`make bench ARGS=stop`: 20).
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import VENV_BIN, RosProbe, stop_process, wait_until
from std_msgs.msg import Float64, Float64MultiArray

from airdamper_rig.bringup.graph import Graph
from airdamper_rig.net.check import ProcessSockets, process_sockets
from airdamper_rig.net.env import NODE_PORT_SLOTS
from airdamper_rig.net.pki import create_ca, issue_host

pytestmark = [pytest.mark.integration, pytest.mark.graph]

REPEATS = int(os.environ.get("AIRDAMPER_STOP_REPEATS", "1"))
FULL = os.environ.get("AIRDAMPER_STOP_FULL", "") == "1"
ABORT_MARKERS = (
    "terminate called",
    "Aborted",
    "core dumped",
    "Segmentation fault",
    "Fatal Python error",
    "Traceback (most recent call last)",
)
STOP_S = 30.0  # a node that needs longer than this to stop is a failure too (it would be SIGKILLed)
UP_S = 180.0
SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM}
MODES = ("processes", "one_process")
HARDWARE = ["cam_motor", "lvdt_base", "lvdt_sprung", "pressure_controller"]


def combinations(modes: tuple[str, ...]) -> list[tuple[str, str]]:
    """(mode, signal) pairs of a state: all of them with FULL, else two that cover both signals and modes."""
    every = [(m, s) for m in modes for s in SIGNALS]
    if FULL:
        return every
    if len(modes) == 1:
        return [(modes[0], "SIGINT"), (modes[0], "SIGTERM")]
    return [("processes", "SIGTERM"), ("one_process", "SIGINT")]


def cases(modes: tuple[str, ...] = MODES) -> list[tuple[str, str, int]]:
    return [(m, s, r) for m, s in combinations(modes) for r in range(REPEATS)]


CASE_IDS = "mode,sig,repeat"


def stop_every_node(graph: Graph, sig: int) -> dict[str, tuple[int | None, str]]:
    """Signal every node process (no supervisor restarts it), wait for each: (exit code, log) by process."""
    graph.supervisor.stop()
    running = [p for p in graph.processes if p.proc is not None]
    for p in running:
        p.signal_group(sig)
    results: dict[str, tuple[int | None, str]] = {}
    for p in running:
        assert p.proc is not None
        try:
            code: int | None = p.proc.wait(STOP_S)
        except subprocess.TimeoutExpired:
            code = None  # graph.stop() kills it
        p.join_output()
        results[p.name] = (code, p.log_path.read_text(errors="replace"))
    return results


def assert_clean(results: dict[str, tuple[int | None, str]], state: str) -> None:
    problems = []
    for name, (code, log) in results.items():
        if code != 0:
            problems.append(f"{name}: exit code {code} (None: still running after {STOP_S:.0f} s)")
        problems += [f"{name}: {line}" for line in log.splitlines() if any(m in line for m in ABORT_MARKERS)]
    assert not problems, f"{state}: " + "; ".join(problems) + "\n" + _tails(results)


def _tails(results: dict[str, tuple[int | None, str]]) -> str:
    return "\n".join(f"----- {name} -----\n{log[-3000:]}" for name, (_, log) in results.items())


def rtf(mode: str, **more: object) -> dict[str, dict[str, object]]:
    """Overrides: the plant at twice real time (no assertion here is about timing)."""
    return {"sim_plant": {"real_time_factor": 2.0}, **more}  # type: ignore[dict-item]


@pytest.fixture
def graph_dir(ros_domain: int, tmp_path: Path) -> Path:
    return tmp_path / "run"


@pytest.mark.parametrize(CASE_IDS, cases())
def test_stop_while_starting(graph_dir: Path, mode: str, sig: str, repeat: int) -> None:
    """Every process of the sim graph exec'd at once and signalled at a random instant of its start-up
    (imports, rclpy init, parameters, lifecycle, device links not there yet)."""
    graph = Graph(graph_dir, report=lambda _m: None, one_process=mode == "one_process")
    graph.logs_dir.mkdir(parents=True)
    graph.devices_dir.mkdir(parents=True)
    try:
        for p in graph.processes:
            p.start()
        time.sleep(random.SystemRandom().uniform(0.0, 2.5))  # the state: a random instant of start-up
        results = stop_every_node(graph, SIGNALS[sig])
    finally:
        graph.stop()
    assert_clean(results, "while starting")


@pytest.mark.parametrize(CASE_IDS, cases())
def test_stop_while_a_board_is_missing(graph_dir: Path, mode: str, sig: str, repeat: int) -> None:
    """The hardware nodes on the lab's config with ports that do not exist: up, retrying to open them."""
    missing = graph_dir / "no_such_board"
    overrides = {n: {"port": str(missing / n)} for n in HARDWARE}
    graph = Graph(
        graph_dir,
        sim=False,
        only=HARDWARE,
        overrides=overrides,
        report=lambda _m: None,
        one_process=mode == "one_process",
    )
    with graph:
        graph.wait_until_up(UP_S)
        results = stop_every_node(graph, SIGNALS[sig])
    assert_clean(results, "while a board is missing")


def _free_port_block(count: int) -> int:
    """A base port with ``count`` free TCP ports above it on 127.0.0.1."""
    rng = random.SystemRandom()
    for _ in range(200):
        base = rng.randrange(20000, 30000)
        try:
            for port in range(base, base + count):
                with socket.socket() as s:
                    s.bind(("127.0.0.1", port))
        except OSError:
            continue
        return base
    raise RuntimeError("no free block of TCP ports")


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    lab_dir = tmp_path_factory.mktemp("lab")
    create_ca(lab_dir)
    issue_host(lab_dir, "rig")
    issue_host(lab_dir, "ws")
    return lab_dir


@pytest.mark.parametrize("side", ["connecting", "listening"])
@pytest.mark.parametrize(CASE_IDS, cases(("processes",)))
def test_stop_while_a_tls_peer_never_connected(
    graph_dir: Path, lab: Path, monkeypatch: pytest.MonkeyPatch, side: str, mode: str, sig: str, repeat: int
) -> None:
    """The secured graph (AIRDAMPER_NET: TLS over TCP, shared memory on the host) of sim_plant and the
    pressure controller: connecting to a peer on 127.0.0.1 that never answers, or listening where no peer
    ever connects. The processes are started without the graph's own client (this test process is not on
    the secured profile, and the net guard would refuse it); the state is reached once each has its DDS
    participant (and the listener its TCP port). --one-process cannot run with AIRDAMPER_NET."""
    base = _free_port_block(len(NODE_PORT_SLOTS))
    if side == "connecting":
        monkeypatch.setenv("AIRDAMPER_NET", str(lab / "ws"))
        monkeypatch.setenv("AIRDAMPER_PEERS", f"127.0.0.1:{base}")
    else:
        monkeypatch.setenv("AIRDAMPER_NET", str(lab / "rig"))
        monkeypatch.setenv("AIRDAMPER_NET_PORT", str(base))
    graph = Graph(
        graph_dir, only=["sim_plant", "pressure_controller"], overrides=rtf(mode), report=lambda _m: None
    )
    graph.logs_dir.mkdir(parents=True)
    graph.devices_dir.mkdir(parents=True)
    controller_port = base + NODE_PORT_SLOTS.index("pressure_controller")
    try:
        for p in graph.processes:
            p.start()

        def in_state() -> bool:
            sockets = {p.name: _sockets(p.pid) for p in graph.processes}
            listening = side == "connecting" or controller_port in sockets["pressure_controller"].tcp_listen
            return all(s.has_participant for s in sockets.values()) and listening

        assert wait_until(in_state, UP_S, 0.2), _logs(graph)
        results = stop_every_node(graph, SIGNALS[sig])
    finally:
        graph.stop()
    assert_clean(results, f"while a TLS peer never connected ({side})")


def _sockets(pid: int | None) -> ProcessSockets:
    try:
        return process_sockets(pid) if pid is not None else ProcessSockets()
    except FileNotFoundError:  # exited: never in the state
        return ProcessSockets()


def _logs(graph: Graph) -> str:
    return "\n".join(
        p.log_path.read_text(errors="replace")[-2000:] for p in graph.processes if p.log_path.exists()
    )


@pytest.fixture
def sim_graph(graph_dir: Path, request: pytest.FixtureRequest) -> Iterator[tuple[Graph, RosProbe]]:
    mode = request.node.callspec.params["mode"]
    graph = Graph(graph_dir, overrides=rtf(mode), report=lambda _m: None, one_process=mode == "one_process")
    with graph:
        graph.wait_until_up(UP_S)
        probe = RosProbe()
        try:
            yield graph, probe
        finally:
            probe.close()


@pytest.mark.parametrize(CASE_IDS, cases())
def test_stop_mid_fill(sim_graph: tuple[Graph, RosProbe], mode: str, sig: str, repeat: int) -> None:
    """zeta_a 0.25 needs about 3.5 bar: signalled while the valve is filling (its command above 0.5)."""
    graph, probe = sim_graph
    valve = probe.collect("/damper/valve_command", Float64)
    assert probe.set_parameters("/pressure_controller", {"target_zeta_a": 0.25}, timeout_s=60.0) == [""]
    assert wait_until(lambda: any(m.data > 0.5 for m in valve), 60.0), [m.data for m in valve[-20:]]
    results = stop_every_node(graph, SIGNALS[sig])
    assert_clean(results, "mid-fill")


@pytest.mark.parametrize(CASE_IDS, cases())
def test_stop_mid_sweep(
    sim_graph: tuple[Graph, RosProbe], tmp_path: Path, mode: str, sig: str, repeat: int
) -> None:
    """`airdamper sweep` against the graph: signalled once its first point has arrived (the cam turning,
    the estimator in a dwell, the pressure held)."""
    graph, probe = sim_graph
    points = probe.collect("/transmissibility/point", Float64MultiArray)
    out = tmp_path / "sweep.out"
    with open(out, "wb") as log:
        sweep = subprocess.Popen(
            [str(VENV_BIN / "airdamper"), "sweep", "--lambda", "0.9,1.0,1.1,1.2", "--no-record"],
            stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path, start_new_session=True,
        )  # fmt: skip
    try:
        assert wait_until(lambda: len(points) > 0 or sweep.poll() is not None, 240.0, 0.2), out.read_text()
        assert sweep.poll() is None, out.read_text()
        results = stop_every_node(graph, SIGNALS[sig])
    finally:
        stop_process(sweep, timeout_s=60.0)
    assert_clean(results, "mid-sweep")
