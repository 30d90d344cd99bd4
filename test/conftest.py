"""Shared fixtures: DDS isolation per test, real node processes, and an in-test rclpy probe.

Integration tests start the real executables from the venv as separate processes over DDS; nothing at the
ROS level is mocked. Every test that touches ROS gets its own random ROS_DOMAIN_ID.

Lanes (docs/performance.md, "Test time"): `make test` runs three pytest-xdist workers with ``--dist
loadgroup``. A test marked ``graph`` (it starts a whole sim graph: sim_plant and its nodes) joins one of
GRAPH_LANES xdist groups (by its module), so at most two graphs run at once, each lane one test after the
other; the pure tests and the small integration tests fill the rest. ``graph`` implies ``integration``. A
module whose tests share a module-scoped fixture of its own is one xdist group too (built once).
"""

from __future__ import annotations

import fcntl
import os
import random
import signal
import subprocess
import sys
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from suite_summary import pytest_runtest_logreport, pytest_sessionstart, pytest_terminal_summary
from unit_lane import mark_long_tests

from airdamper_rig.devices.emulators import BoardEmulator
from airdamper_rig.rosclient import RosClient

__all__ = [
    "pytest_runtest_logreport",
    "pytest_sessionstart",
    "pytest_terminal_summary",
]  # the summary of where the time went

VENV_BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
SIM_REAL_TIME_FACTOR = 3.0
"""The plant's speed in sim tests whose assertions are all in plant time or on the measurement (points,
stamps, fits, board dialogues in device time; no wall-clock bound). The pacer never bursts: a plant that
falls behind is rebased, and it holds while a host does not read its board (sim/pacing.py, sim/stepping.py),
so on a saturated machine it runs as fast as the machine lets it, with no sample lost on a board link; on a
free one 3x is what a graph keeps up with beside the suite's other lane (docs/performance.md, bench_graph:
5x alone, 3x at load 7)."""


DOMAIN_IDS = (*range(1, 102), *range(215, 233))
"""ROS_DOMAIN_IDs whose DDS ports stay clear of Linux's ephemeral range."""
DOMAIN_LOCKS = Path(os.environ.get("AIRDAMPER_DOMAIN_LOCKS", "/tmp/airdamper-ros-domains"))
"""One lock file per ROS_DOMAIN_ID: a test run (or xdist worker) holds its domains' locks, so two runs
on this machine never share a domain, whatever they picked."""
_held_domains: dict[int, int] = {}  # domain -> fd of its lock file, held by this process


def random_domain_id() -> int:
    """A random ROS_DOMAIN_ID that no other process on this machine holds; held until
    :func:`release_domain_id` (or this process ends)."""
    DOMAIN_LOCKS.mkdir(mode=0o1777, parents=True, exist_ok=True)
    rng = random.SystemRandom()
    deadline = time.monotonic() + 600.0
    while True:
        for domain in rng.sample(DOMAIN_IDS, len(DOMAIN_IDS)):
            if domain in _held_domains:
                continue
            fd = os.open(DOMAIN_LOCKS / f"{domain}.lock", os.O_CREAT | os.O_RDWR, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                continue
            _held_domains[domain] = fd
            return domain
        if time.monotonic() > deadline:
            raise RuntimeError(f"every ROS_DOMAIN_ID is held by another process ({DOMAIN_LOCKS})")
        time.sleep(1.0)


def release_domain_id(domain: int) -> None:
    """Let other processes use ``domain`` again."""
    fd = _held_domains.pop(domain, None)
    if fd is not None:
        os.close(fd)


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A random ROS_DOMAIN_ID and localhost-only discovery for this test and its children."""
    domain = random_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("PYTHONUNBUFFERED", "1")
    yield domain
    release_domain_id(domain)


class NodeProcesses:
    """Starts executables as real processes; stops them (SIGINT, then SIGKILL) at teardown."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.started: list[tuple[str, subprocess.Popen, Path]] = []

    def start(self, executable: str, *args: str, name: str | None = None) -> subprocess.Popen:
        """Start ``.venv/bin/<executable> args...``; output goes to ``<log_dir>/<name>.log``."""
        name = name or executable
        log_path = self.log_dir / f"{name}.log"
        log = open(log_path, "wb")  # noqa: SIM115 - closed by the process lifetime
        proc = subprocess.Popen(
            [str(VENV_BIN / executable), *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=os.environ.copy(),
            start_new_session=True,
        )
        self.started.append((name, proc, log_path))
        return proc

    def log(self, name: str) -> str:
        for n, _, path in self.started:
            if n == name:
                return path.read_text(errors="replace")
        raise KeyError(name)

    def stop(self, proc: subprocess.Popen, timeout_s: float = 10.0) -> int | None:
        return stop_process(proc, timeout_s=timeout_s)

    def stop_all(self) -> None:
        for _, proc, _ in reversed(self.started):
            self.stop(proc)

    def dump_logs(self) -> str:
        return "\n".join(
            f"----- {n} -----\n{p.read_text(errors='replace')[-4000:]}" for n, _, p in self.started
        )


@pytest.fixture
def processes(ros_domain: int, tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[NodeProcesses]:
    group = NodeProcesses(tmp_path)
    yield group
    group.stop_all()
    report = getattr(request.node, "rep_call", None)
    if report is not None and report.failed:
        print(group.dump_logs())


GRAPH_LANES = 2
"""Whole sim graphs that run at once (`make test`): each lane is an xdist group, one graph at a time."""
LANE_OF_MODULE = {  # measured seconds (2026-12-25) balanced over the lanes; unlisted modules: by name
    "test_bringup_graph": 1,  # 190 s
    "test_sweep": 1,  # 155 s
    "test_safety_sim": 1,  # 55 s
    "test_firmware_sweep": 1,  # 30 s
    "test_view_page": 1,  # 30 s
    "test_view_bridge": 1,  # 20 s
    "test_tune_sim": 2,  # 130 s
    "test_identification_sim": 2,  # 95 s
    "test_net_netns": 2,  # 75 s
    "test_hardware_nodes_sim": 2,  # 45 s
    "test_clean_stop": 2,  # 150 s
}
PURE_NICENESS = 5
"""Pure tests run at this niceness under xdist (as root): the graphs' processes keep the CPU they need (a
pure test gets about a third of a graph process's share; at 10 the pure tests that wait on threads or ptys
starved on a saturated machine)."""


def graph_lane(module: str) -> str:
    """The xdist group of a ``graph`` test's module: ``graph-1`` ... ``graph-<GRAPH_LANES>``."""
    lane = LANE_OF_MODULE.get(module, zlib.crc32(module.encode()) % GRAPH_LANES + 1)
    return f"graph-{lane}"


def uses_own_module_fixture(item: pytest.Item) -> bool:
    """Whether ``item`` uses a module-scoped fixture of its own module (a colcon build, a board in simavr,
    2000 simulated dwells): its module's tests then share one xdist worker, so the fixture is built once,
    not once per worker that draws one of them."""
    module_id = item.nodeid.split("::")[0]
    fixtureinfo = getattr(item, "_fixtureinfo", None)
    if fixtureinfo is None:
        return False
    return any(
        fixturedef.scope == "module" and fixturedef.baseid == module_id
        for fixturedefs in fixtureinfo.name2fixturedefs.values()
        for fixturedef in fixturedefs
    )


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """``graph`` tests: also ``integration`` (before ``-m`` selects), in their lane, and first (the longest
    units start first; their order within a module is kept: module-scoped graphs rely on it). The long pure
    tests: ``slow``, left out of `make unit` (test/unit_lane.py)."""
    mark_long_tests(items)
    for item in items:
        module = item.module.__name__ if item.module else ""
        if item.get_closest_marker("graph") is not None:
            item.add_marker(pytest.mark.integration)
            item.add_marker(pytest.mark.xdist_group(graph_lane(module)))
        elif uses_own_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(f"module-{module}"))
        if item.get_closest_marker("integration") is not None and INTEGRATION_RERUNS:
            # known load defect (issue 26): on a saturated 2-core machine the pressure loop can miss frames
            # and a graph test fail that passes alone; the summary shows every rerun ('R'): it stays visible
            item.add_marker(pytest.mark.flaky(reruns=INTEGRATION_RERUNS, reruns_delay=2))
    items.sort(key=lambda item: item.get_closest_marker("graph") is None)


# process tests only; pure tests never rerun. AIRDAMPER_TEST_RERUNS=0 counts N of N (no second chance)
INTEGRATION_RERUNS = int(os.environ.get("AIRDAMPER_TEST_RERUNS", "2"))
_graphs_in_session = False  # set at collection (each xdist worker collects): only then are pure tests niced


def pytest_collection_finish(session: pytest.Session) -> None:
    """Whether a graph test is in the run, after ``-m`` deselected (`make unit` collects the graph modules
    too: set at the marking above, its pure tests ran niced)."""
    global _graphs_in_session
    _graphs_in_session = any(item.get_closest_marker("graph") is not None for item in session.items)


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Under xdist as root, with graphs in the run: pure tests at PURE_NICENESS, tests that start processes
    at 0 (inherited). `make unit` (no graph) keeps every test at 0: niced, it lost the CPU to other jobs."""
    if _graphs_in_session and "PYTEST_XDIST_WORKER" in os.environ and os.geteuid() == 0:
        pure = item.get_closest_marker("integration") is None
        os.setpriority(os.PRIO_PROCESS, 0, PURE_NICENESS if pure else 0)


@pytest.hookimpl(tryfirst=True, hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    outcome = yield
    rep = outcome.get_result()
    setattr(item, f"rep_{rep.when}", rep)


class RosProbe(RosClient):
    """The project's foreign client (RosClient) as a test probe: one node, spun in a background thread."""

    def __init__(self) -> None:
        super().__init__("test_probe")

    def collect(self, topic: str, msg_type: Any, qos: Any = 100) -> list[Any]:
        """Subscribe and return the live list the messages are appended to."""
        received: list[Any] = []
        self.subscribe(topic, msg_type, received.append, qos)
        return received

    def call(self, future: Any, timeout_s: float = 10.0) -> Any:
        """Wait for a future completed by the background executor (TimeoutError otherwise)."""
        return self.wait_for(future, timeout_s)


@pytest.fixture
def ros_probe(ros_domain: int) -> Iterator[RosProbe]:
    probe = RosProbe()
    yield probe
    probe.close()


def wait_until(predicate: Callable[[], bool], timeout_s: float, interval_s: float = 0.05) -> bool:
    """Poll ``predicate`` until it is true or the timeout passes; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return bool(predicate())


def diagnostic_level(status: Any) -> int:
    """DiagnosticStatus.level as an int (a ROS byte: bytes in Python)."""
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


def stop_process(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout_s: float = 10.0) -> int | None:
    """Send ``sig`` and wait; SIGKILL the process group after ``timeout_s`` (then the code is None)."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
            return None
    return proc.returncode


Physics = Callable[[BoardEmulator, float, float], None]


class BoardPlant:
    """Plays one emulated board in a thread: ``physics(board, t_s, dt_s)`` at each of the board's sample
    instants (plant time = steady clock since start), the board serviced every ~4 ms. Hold ``lock`` to
    touch the board or the physics from the test; ``swap`` puts another board in (a replugged cable)."""

    def __init__(self, board: BoardEmulator, physics: Physics) -> None:
        self.board = board
        self.physics = physics
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        t0 = time.monotonic()
        next_t = 0.0
        while not self._stop.is_set():
            t = time.monotonic() - t0
            with self.lock:
                self.board.service()
                while next_t <= t:
                    dt = 1.0 / self.board.sample_rate_hz
                    self.physics(self.board, next_t, dt)
                    next_t += dt
            time.sleep(0.004)

    def swap(self, board: BoardEmulator) -> None:
        with self.lock:
            self.board = board

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.board.close()
