"""The node graph: which nodes, with which parameter files, started and supervised together.

``graph_nodes()`` is the single source for ``airdamper up`` and ``launch/rig.launch.py``. ``Graph`` starts
each node as its own process (own process group), keeps per-node logs in ``run_dir/logs/<node>.log``,
restarts a node that crashes (bounded, with backoff, reported), waits until every node is in the ROS graph
with its parameter services answering, and stops everything cleanly. With ``one_process`` every node runs in
one process, each on an executor thread of its own (nodes/container.py), supervised the same way: reports
and logs still name each node, and a crash restarts the process with every node's run-time parameters.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from airdamper_rig.bringup.ament import config_file, resolve_executable
from airdamper_rig.bringup.parameter_memory import ParameterMemory, changed_parameters, describe
from airdamper_rig.bringup.supervisor import ManagedProcess, Reporter, RestartPolicy, Supervisor, stop_all
from airdamper_rig.net.isolation import ensure_dds_isolation

# hardware node -> the board (device link name under run_dir/devices/) its `port` points at in simulation
SIM_BOARDS: dict[str, str] = {
    "cam_motor": "cam_motor",
    "lvdt_base": "lvdt_base",
    "lvdt_sprung": "lvdt_sprung",
    "pressure_controller": "pressure",
}


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: its node name, the executable and extra command-line arguments."""

    name: str
    executable: str
    extra_args: tuple[str, ...] = ()


def graph_nodes(sim: bool, view: bool = False) -> list[NodeSpec]:
    """The graph in start order: sim_plant first (sim only: it creates the device links), then the nodes,
    then (view) the Foxglove bridge."""
    nodes = [NodeSpec("sim_plant", "sim_plant")] if sim else []
    nodes += [
        NodeSpec("cam_motor", "cam_motor"),
        NodeSpec("lvdt_base", "lvdt_publisher", ("--ros-args", "-r", "__node:=lvdt_base")),
        NodeSpec("lvdt_sprung", "lvdt_publisher", ("--ros-args", "-r", "__node:=lvdt_sprung")),
        NodeSpec("pressure_controller", "pressure_controller"),
        NodeSpec("transmissibility_estimator", "transmissibility_estimator"),
    ]
    if view:
        nodes.append(NodeSpec("foxglove_bridge", "foxglove_bridge"))
    return nodes


def node_name_of(executable: str, args: Sequence[str]) -> str:
    """The node name a command line runs: its ``__node:=`` remap, else the graph's name for the executable."""
    for arg in reversed(args):
        if arg.startswith("__node:="):
            return arg.split(":=", 1)[1]
    defaults = {n.executable: n.name for n in graph_nodes(sim=True) if not n.extra_args}
    return defaults.get(executable, executable)


def select_nodes(nodes: Sequence[NodeSpec], only: Sequence[str]) -> list[NodeSpec]:
    """The nodes named in ``only`` (all when empty), in graph order; GraphError naming unknown ones."""
    if not only:
        return list(nodes)
    unknown = sorted(set(only) - {n.name for n in nodes})
    if unknown:
        raise GraphError(
            f"--only names nodes not in the graph: {', '.join(unknown)} "
            f"(nodes: {', '.join(n.name for n in nodes)})"
        )
    return [n for n in nodes if n.name in only]


def net_guard() -> Any:
    """The fail-closed guard of airdamper_rig.net when AIRDAMPER_NET is set, else None."""
    if not os.environ.get("AIRDAMPER_NET"):
        return None
    from airdamper_rig.net.env import net_config
    from airdamper_rig.net.guard import NetGuard

    config = net_config()
    return None if config is None else NetGuard(config)


def default_params_files(sim: bool, firmware: bool = False) -> list[Path]:
    """config/rig.yaml, then (sim) config/sim.yaml, then (firmware) config/sim_firmware.yaml: later files
    win."""
    files = [config_file("rig.yaml")] + ([config_file("sim.yaml")] if sim else [])
    return files + ([config_file("sim_firmware.yaml")] if sim and firmware else [])


def sim_device_parameters(device_dir: Path) -> dict[str, dict[str, Any]]:
    """Per-node parameters that point sim_plant and every hardware node at the boards in ``device_dir``."""
    params: dict[str, dict[str, Any]] = {"sim_plant": {"device_dir": str(device_dir)}}
    for node, board in SIM_BOARDS.items():
        params[node] = {"port": str(device_dir / board)}
    return params


def parameters_set_in(params_files: Sequence[Path], names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Node -> {name: value} of the parameters among ``names`` that the params files set in a node's own
    section (``node`` or ``/node``; later files win). Unreadable files are left to the nodes to report."""
    found: dict[str, dict[str, Any]] = {}
    for path in params_files:
        try:
            doc = yaml.safe_load(Path(path).read_text())
        except (OSError, yaml.YAMLError):
            continue
        for key, section in (doc or {}).items() if isinstance(doc, dict) else ():
            values = section.get("ros__parameters") if isinstance(section, dict) else None
            if str(key) != "/**" and isinstance(values, dict):
                chosen = {name: values[name] for name in names if name in values}
                if chosen:
                    found.setdefault(str(key).lstrip("/"), {}).update(chosen)
    return found


def merge_parameters(*layers: Mapping[str, Mapping[str, object]]) -> dict[str, dict[str, object]]:
    """Merge node -> {parameter: value} mappings; later layers win parameter by parameter."""
    merged: dict[str, dict[str, object]] = {}
    for layer in layers:
        for node, values in layer.items():
            merged.setdefault(node, {}).update(values)
    return merged


def write_params_file(parameters: Mapping[str, Mapping[str, object]], path: Path) -> Path:
    """Write node -> {parameter: value} as a ros2 parameter YAML file (``node: {ros__parameters: ...}``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {node: {"ros__parameters": dict(values)} for node, values in parameters.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def node_command(spec: NodeSpec, params_files: Sequence[Path]) -> tuple[list[str], dict[str, str]]:
    """argv and environment for one node: the resolved executable, its extra args, then the params files."""
    resolved = resolve_executable(spec.executable)
    ros_args = ["--ros-args"]
    for path in params_files:
        ros_args += ["--params-file", str(path)]
    env = resolved.environment()
    ensure_dds_isolation(env, node=spec.name)
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return [*resolved.argv, *spec.extra_args, *ros_args], env


# the executables nodes/container.py can host (its NODE_CLASSES); others (the Foxglove bridge) keep a process
CONTAINER_EXECUTABLES = frozenset(
    {"sim_plant", "cam_motor", "lvdt_publisher", "pressure_controller", "transmissibility_estimator"}
)


def container_command(
    specs: Sequence[NodeSpec], params_files: Sequence[Path]
) -> tuple[list[str], dict[str, str]]:
    """argv and environment of the one-process graph: nodes/container.py hosting ``specs`` in order."""
    ros_args = ["--ros-args"]
    for path in params_files:
        ros_args += ["--params-file", str(path)]
    env = dict(os.environ)
    ensure_dds_isolation(env)
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    nodes = [f"{spec.name}={spec.executable}" for spec in specs]
    return [sys.executable, "-m", "airdamper_rig.nodes.entry", "container", *nodes, *ros_args], env


def _stderr_reporter(message: str) -> None:
    print(f"[graph] {message}", file=sys.stderr, flush=True)


def parameters_answer(client: Any, node_name: str, timeout_s: float = 2.0) -> bool:
    """True when ``node_name``'s parameter services exist and list_parameters answers (client: RosClient)."""
    params = client.parameter_client(f"/{node_name.lstrip('/')}")
    if not params.services_are_ready():
        return False
    try:
        client.wait_for(params.list_parameters(), timeout_s)
    except TimeoutError:
        return False
    return True


class GraphError(RuntimeError):
    """The graph could not be brought up (missing executable, node gave up, timeout)."""


class Graph:
    """Context manager: start every node of ``graph_nodes(sim)`` as its own process, supervise, stop."""

    def __init__(
        self,
        run_dir: Path,
        *,
        sim: bool = True,
        firmware: bool = False,
        view: bool = False,
        params_files: Sequence[Path] = (),
        overrides: Mapping[str, Mapping[str, object]] = {},
        only: Sequence[str] = (),
        restart_limit: int = 3,
        echo: bool = False,
        report: Reporter | None = None,
        stop_grace_s: float = 10.0,
        one_process: bool = False,
    ) -> None:
        self.run_dir = Path(run_dir).resolve()
        self.sim = sim
        if firmware and not sim:
            raise GraphError("firmware boards run in the simulated plant: firmware needs sim")
        self.nodes = select_nodes(graph_nodes(sim, view), only)
        self.report = report or _stderr_reporter
        self.stop_grace_s = stop_grace_s
        if restart_limit < 0:
            raise GraphError(f"restart_limit must be >= 0, got {restart_limit}")
        for path in params_files:
            if not Path(path).is_file():
                raise GraphError(f"params file not found: {path}")
        unknown = sorted(set(overrides) - {n.name for n in graph_nodes(sim, view)} - {"/**"})
        if unknown:
            raise GraphError(f"overrides name nodes not in the graph: {', '.join(unknown)}")
        # a port (or the sim's device_dir) that the user's params files set wins over the generated one: the
        # ports file of `airdamper boards` maps the nodes onto a sim whose links are not named after boards
        given = parameters_set_in(params_files, ("port", "device_dir"))
        self._devices_dir = Path(given.get("sim_plant", {}).get("device_dir", self.run_dir / "devices"))
        sim_ports = sim_device_parameters(self.devices_dir) if sim else {}
        for node, values in given.items():
            for name in values:
                sim_ports.get(node, {}).pop(name, None)
        self.ports = {n: str(v["port"]) for n, v in merge_parameters(sim_ports, given).items() if "port" in v}
        generated = merge_parameters({n: v for n, v in sim_ports.items() if v}, overrides)
        self.params_files = [
            *default_params_files(sim, firmware),
            *(Path(p).resolve() for p in params_files),
        ]
        if generated:
            self.params_files.append(write_params_file(generated, self.run_dir / "params" / "graph.yaml"))
        if one_process and os.environ.get("AIRDAMPER_NET"):
            raise GraphError(
                "--one-process cannot run with AIRDAMPER_NET: every node needs its own TLS listening port "
                "(docs/network.md); start the graph as separate processes"
            )
        self._lock = threading.Lock()
        self.one_process = one_process
        self.processes: list[ManagedProcess] = []
        hosted = [n for n in self.nodes if n.executable in CONTAINER_EXECUTABLES] if one_process else []
        if hosted:
            argv, env = container_command(hosted, self.params_files)
            log = self.logs_dir / "graph.log"
            self.processes.append(
                ManagedProcess(
                    "graph",
                    argv,
                    env,
                    log,
                    echo=echo,
                    echo_lock=self._lock,
                    nodes=[n.name for n in hosted],
                    node_executable=True,
                )
            )
        for spec in [n for n in self.nodes if n not in hosted]:
            argv, env = node_command(spec, self.params_files)
            self.processes.append(
                ManagedProcess(
                    spec.name,
                    argv,
                    env,
                    self.logs_dir / f"{spec.name}.log",
                    echo=echo,
                    echo_lock=self._lock,
                    node_executable=True,
                )
            )
        self._base_argv = {p.name: list(p.argv) for p in self.processes}
        self.parameters = ParameterMemory(self.node_names)
        self.boards: dict[str, dict[str, str]] = {}  # node -> its board's IDN, as /diagnostics says it
        self._client: Any = None
        self.supervisor = Supervisor(
            self.processes, RestartPolicy(limit=restart_limit), self.report, before_restart=self._restore
        )
        self.net_guard = net_guard()

    @property
    def logs_dir(self) -> Path:
        return self.run_dir / "logs"

    @property
    def devices_dir(self) -> Path:
        """Where sim_plant creates its board links: run_dir/devices unless a params file sets device_dir."""
        return self._devices_dir

    @property
    def node_names(self) -> list[str]:
        return [n.name for n in self.nodes]

    def process(self, name: str) -> ManagedProcess:
        """The process of node ``name`` (in the one-process graph: the one process, also by name 'graph')."""
        for p in self.processes:
            if p.name == name or name in p.nodes:
                return p
        raise KeyError(f"no node {name!r} in the graph (nodes: {', '.join(self.node_names)})")

    def start(self) -> None:
        """Start every node at once (sim_plant first) and supervise. The board nodes do not wait for
        sim_plant's device links: their drivers retry opening every 0.1 s until the first connect, so the
        nodes' start-up overlaps the plant's.

        Children get SIGTERM if the thread calling start() dies (PR_SET_PDEATHSIG): call it from a thread
        that lives as long as the graph (normally the main thread). If a start fails, what runs is stopped.
        """
        self.logs_dir.mkdir(parents=True, exist_ok=True)
        if self.sim:
            self.devices_dir.mkdir(parents=True, exist_ok=True)
        self._watch_parameters()
        try:
            for p in self.processes:
                p.start()
                for node in p.nodes:
                    self.report(f"started {node} (pid {p.pid}), log {self.logs_dir / f'{node}.log'}")
        except OSError as exc:
            self.stop()
            raise GraphError(f"cannot start {p.name}: {exc}") from exc
        self.supervisor.start()

    def _watch_parameters(self) -> None:
        """Remember every run-time parameter change of the graph's nodes (before any node starts) and each
        hardware node's board IDN (for run.json)."""
        from diagnostic_msgs.msg import DiagnosticArray
        from rcl_interfaces.msg import ParameterEvent
        from rclpy.qos import qos_profile_parameter_events

        from airdamper_rig import contract
        from airdamper_rig.rosclient import RosClient
        from airdamper_rig.runfolder import board_identities

        self._client = RosClient(f"airdamper_up_{os.getpid()}")
        self._client.subscribe(
            "/parameter_events",
            ParameterEvent,
            lambda event: self.parameters.record(event.node, changed_parameters(event)),
            qos_profile_parameter_events,
        )
        self._client.subscribe(
            contract.DIAGNOSTICS.name,
            DiagnosticArray,
            lambda msg: self.boards.update(
                {n: b for n, b in board_identities(msg.status).items() if n in self.node_names}
            ),
        )

    def _restore(self, process: ManagedProcess) -> None:
        """Before a restart: start the node(s) with the parameters given at run time (last file wins)."""
        process.argv = list(self._base_argv[process.name])
        for node in process.nodes:
            path = self.parameters.write(node, self.run_dir / "params" / "runtime")
            if path is not None:
                process.argv += ["--params-file", str(path)]
                restored = describe(self.parameters.values(node))
                self.report(f"{node}: restoring run-time parameters {restored}")

    def check_network(self, *, force: bool = False) -> None:
        """With AIRDAMPER_NET: NetError when a running node is off the secured profile (see net/guard.py)."""
        if self.net_guard is not None:
            self.net_guard.check(
                [(p.name, p.pid if p.alive() else None) for p in self.processes], force=force
            )

    def wait_until_up(self, timeout_s: float = 60.0) -> None:
        """Block until every node is in the ROS graph and answers its parameter services.

        Raises GraphError naming the nodes still missing (or given up) when ``timeout_s`` passes. With
        AIRDAMPER_NET, every node must also have passed the network check (NetError when one fails).
        """
        probe = self._client
        if probe is None:
            raise GraphError("the graph is not started")
        deadline = time.monotonic() + timeout_s
        waiting = list(self.node_names)
        while waiting:
            if self.supervisor.failed:
                raise GraphError(
                    "nodes gave up: " + "; ".join(f"{n}: {w}" for n, w in self.supervisor.failed.items())
                )
            if time.monotonic() > deadline:
                raise GraphError(f"graph not up after {timeout_s:.0f} s; waiting for: {', '.join(waiting)}")
            self.check_network()
            visible = {name for name, _ in probe.node.get_node_names_and_namespaces()}
            waiting = [n for n in waiting if not (n in visible and parameters_answer(probe, n, 2.0))]
            if not waiting and self.net_guard is not None:
                self.check_network(force=True)
                waiting = [n for n in self.node_names if not self.net_guard.all_passed([n])]
            if waiting:
                time.sleep(0.25)

    def stop(self) -> None:
        """Stop supervising, then SIGINT every node's process group, SIGKILL what is left after the grace."""
        self.supervisor.stop()
        stop_all(list(reversed(self.processes)), grace_s=self.stop_grace_s, report=self.report)
        if self._client is not None:
            self._client.close()
            self._client = None

    def __enter__(self) -> Graph:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
