"""What the commissioning verbs (boards, calibrate, check, commission) need of the rig besides its boards:
with --sim, a simulated plant (one that runs in the ROS domain, else sim_plant started alone) and its
fixtures; and the operator, who moves cores, sets reference pressures and types what the gauges read.

On the real rig the operator is the person at the terminal. With --sim the sim does the moving (fixture_*
parameters of sim_plant: a clamped LVDT core, the transducer on a reference pressure) and the operator
still answers the prompts unless --yes, so a test can type a mistaken gauge reading.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

SIM_NODE = "sim_plant"
DISCOVERY_S = 10.0  # how long to look for a sim_plant running in the domain (3 s missed it at load 15)


class AccessError(RuntimeError):
    """The rig cannot be reached as asked: one line."""


def add_sim_arguments(parser: Any) -> None:
    """--sim, --params, --real-time-factor, --yes: shared by the commissioning verbs."""
    parser.add_argument(
        "--sim",
        action="store_true",
        help="the simulated rig: use the sim_plant running in this ROS domain, else start one (sim_plant "
        "alone); its fixtures stand in for the lab's hands",
    )
    parser.add_argument(
        "--params", type=Path, action="append", default=[], metavar="FILE",
        help="params file(s): the ports file, a calibration; with --sim also the simulated rig's (sim_plant)",
    )  # fmt: skip
    parser.add_argument(
        "--real-time-factor", type=float, default=None, help="--sim, when it starts sim_plant: plant speed"
    )
    parser.add_argument(
        "--yes", action="store_true", help="answer every prompt with its default (unattended; needs --sim)"
    )


class SimRig:
    """A simulated plant for the commissioning verbs: attached when one answers in the domain, else started
    (and stopped at close). ``set`` changes its parameters (fixtures, faults); a refusal raises."""

    def __init__(self, run_dir: Path, params_files: Sequence[Path], real_time_factor: float | None) -> None:
        self.run_dir = run_dir
        self.params_files = list(params_files)
        self.real_time_factor = real_time_factor
        self.graph: Any = None
        self.client: Any = None
        self.values: dict[str, object] = {}

    def start(self, up_timeout_s: float = 120.0) -> SimRig:
        from airdamper_rig.rosclient import RosClient

        self.client = RosClient("airdamper_commissioning")
        if not self._running():
            self._start_plant(up_timeout_s)
        self.values = self.client.dump_parameters(f"/{SIM_NODE}", timeout_s=30.0)
        if self.graph is not None:  # one just started: its boards come after its parameter services
            self._wait_for_links(timeout_s=30.0)
        return self

    def _wait_for_links(self, timeout_s: float) -> None:
        """sim_plant answers its parameter services before its boards exist: wait for the four links."""
        from airdamper_rig.commissioning.boards import HARDWARE_NODES

        deadline = time.monotonic() + timeout_s
        while not (self.device_dir.is_dir() and len(list(self.device_dir.iterdir())) >= len(HARDWARE_NODES)):
            if time.monotonic() > deadline:
                raise AccessError(f"sim_plant made no board links in {self.device_dir} in {timeout_s:g} s")
            time.sleep(0.1)

    def _running(self) -> bool:
        deadline = time.monotonic() + DISCOVERY_S
        while time.monotonic() < deadline:
            names = {name for name, _ in self.client.node.get_node_names_and_namespaces()}
            if SIM_NODE in names:
                return True
            time.sleep(0.2)
        return False

    def _start_plant(self, up_timeout_s: float) -> None:
        from airdamper_rig.bringup.graph import Graph

        overrides: dict[str, dict[str, object]] = {}
        if self.real_time_factor is not None:
            overrides[SIM_NODE] = {"real_time_factor": float(self.real_time_factor)}
        print(f"starting sim_plant (logs in {self.run_dir / 'logs'}) ...", file=sys.stderr)
        self.graph = Graph(
            self.run_dir, sim=True, params_files=self.params_files, overrides=overrides, only=[SIM_NODE]
        )
        try:
            self.graph.start()
            self.graph.wait_until_up(timeout_s=up_timeout_s)
        except BaseException:
            self.graph.stop()
            self.graph = None
            raise

    @property
    def device_dir(self) -> Path:
        return Path(str(self.values.get("device_dir", "")))

    @property
    def real_time_factor_in_use(self) -> float:
        value = self.values.get("real_time_factor", 1.0)
        return float(value) if isinstance(value, int | float) else 1.0

    def set(self, **values: object) -> None:
        reasons = self.client.set_parameters(f"/{SIM_NODE}", values)
        refused = [f"{n}: {r}" for n, r in zip(values, reasons, strict=True) if r]
        if refused:
            raise AccessError(f"sim_plant refused {'; '.join(refused)}")

    def release_fixtures(self) -> None:
        """Every fixture off: cores follow the plant, the transducer reads the tank."""
        self.set(
            fixture_lvdt_base_clamped=False,
            fixture_lvdt_sprung_clamped=False,
            fixture_pressure_reference=False,
        )

    def close(self) -> None:
        try:
            if self.client is not None:
                self.release_fixtures()
        except (AccessError, TimeoutError, RuntimeError):
            pass
        finally:
            if self.graph is not None:
                self.graph.stop()
                self.graph = None
            if self.client is not None:
                self.client.close()
                self.client = None


class Operator:
    """The person at the rig, asked on the terminal. ``yes``: every prompt takes its default."""

    def __init__(self, yes: bool = False, stdin: TextIO | None = None, out: TextIO | None = None) -> None:
        self.yes = yes
        self.stdin = stdin if stdin is not None else sys.stdin
        self.out = out if out is not None else sys.stderr

    def say(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def ask(self, prompt: str) -> str:
        """One line of answer ('' = Enter); AccessError when there is nobody to answer (end of input)."""
        if self.yes:
            self.say(f"{prompt}[--yes]")
            return ""
        self.out.write(prompt)
        self.out.flush()
        line = self.stdin.readline()
        if not line:
            raise AccessError(
                "no answer (end of input): run it at a terminal, or unattended with --sim --yes"
            )
        return line.strip()

    def ask_number(self, prompt: str, default: float, unit_scale: float = 1.0) -> float:
        """A number typed in display units (``unit_scale`` display units per SI unit); Enter = ``default``
        [SI]. Re-asks on a typo."""
        while True:
            text = self.ask(prompt)
            if not text:
                return default
            try:
                value = float(text) / unit_scale
            except ValueError:
                value = math.nan
            if math.isfinite(value):
                return value
            self.say(f"  not a number: {text!r}")

    # ---- what the procedures need done ---------------------------------------------------------------
    def move_sprung_mass(self) -> None:
        self.say("move the sprung mass by hand now: up or down by a few millimetres, and hold it")

    def stop_moving(self) -> None:
        self.say("thank you: let the sprung mass go")

    def set_lvdt(self, node: str, position_m: float) -> float:
        """The core of ``node`` at ``position_m``: returns the position the operator says it is at [m]."""
        return self.ask_number(
            f"set the {node} core to {1e3 * position_m:.3f} mm (gauge block) and press Enter "
            "(or type the position it is at, mm): ",
            position_m,
            1e3,
        )

    def release_lvdt(self, node: str) -> None:
        self.say(f"remove the gauge block: the {node} core is free again")

    def set_reference_pressure(self, pressure_pa: float) -> float:
        """The transducer at about ``pressure_pa``: returns the reference gauge's reading [Pa abs]."""
        return self.ask_number(
            f"connect the transducer to the reference, set {pressure_pa / 1e3:.1f} kPa abs and press Enter "
            "(or type the reference's reading, kPa abs): ",
            pressure_pa,
            1e-3,
        )

    def vent_to_atmosphere(self, barometer_pa: float) -> float:
        """The transducer open to the air: returns the barometer's value [Pa abs]."""
        return self.ask_number(
            f"transducer on the vented tank (valve venting); barometer {barometer_pa / 1e3:.3f} kPa? press "
            "Enter (or type the barometer's reading, kPa): ",
            barometer_pa,
            1e-3,
        )

    def release_reference(self) -> None:
        self.say("reconnect the transducer to the tank")


class SimOperator(Operator):
    """The operator of the simulated rig: the sim's fixtures move the cores and apply the reference
    pressures; the prompts still come unless ``yes``."""

    def __init__(self, sim: SimRig, yes: bool = False, **kwargs: Any) -> None:
        super().__init__(yes, **kwargs)
        self.sim = sim
        self._moved_by_m = 4e-3

    def move_sprung_mass(self) -> None:
        super().move_sprung_mass()
        self.sim.set(fixture_lvdt_sprung_m=self._moved_by_m, fixture_lvdt_sprung_clamped=True)

    def stop_moving(self) -> None:
        super().stop_moving()
        self.sim.set(fixture_lvdt_sprung_clamped=False)

    def set_lvdt(self, node: str, position_m: float) -> float:
        self.sim.set(**{f"fixture_{node}_m": float(position_m), f"fixture_{node}_clamped": True})
        return super().set_lvdt(node, position_m)

    def release_lvdt(self, node: str) -> None:
        self.sim.set(**{f"fixture_{node}_clamped": False})
        super().release_lvdt(node)

    def set_reference_pressure(self, pressure_pa: float) -> float:
        self.sim.set(fixture_pressure_reference_pa=float(pressure_pa), fixture_pressure_reference=True)
        return super().set_reference_pressure(pressure_pa)

    def release_reference(self) -> None:
        self.sim.set(fixture_pressure_reference=False)
        super().release_reference()


HARDWARE_NODE_NAMES = ("cam_motor", "lvdt_base", "lvdt_sprung", "pressure_controller")


def refuse_running_nodes(client: Any) -> None:
    """AccessError when hardware nodes run in the domain: they own the boards (two hosts would both drive
    the valve and the cam). Looks for DISCOVERY_S."""
    deadline = time.monotonic() + DISCOVERY_S
    while time.monotonic() < deadline:
        names = {name for name, _ in client.node.get_node_names_and_namespaces()}
        running = sorted(names & set(HARDWARE_NODE_NAMES))
        if running:
            raise AccessError(
                f"{', '.join(running)} run in this ROS domain and own the boards: stop the graph first"
            )
        time.sleep(0.2)


def params_in_effect(params_files: Sequence[Path], sim: SimRig | None = None) -> dict[str, dict[str, Any]]:
    """Per hardware node, every parameter in effect: config/rig.yaml then the params files (later wins), a
    node's own section over ``/**``; with --sim a port outside the sim's device_dir becomes its board link."""
    import yaml

    from airdamper_rig.bringup.ament import config_file
    from airdamper_rig.bringup.graph import SIM_BOARDS

    shared: dict[str, Any] = {}
    own: dict[str, dict[str, Any]] = {node: {} for node in HARDWARE_NODE_NAMES}
    for path in [config_file("rig.yaml"), *params_files]:
        try:
            doc = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise AccessError(f"cannot read the params file {path}: {exc}") from None
        for key, section in doc.items() if isinstance(doc, dict) else ():
            values = section.get("ros__parameters") if isinstance(section, dict) else None
            if not isinstance(values, dict):
                continue
            name = str(key).lstrip("/")
            if str(key) == "/**":
                shared.update(_flat(values))
            elif name in own:
                own[name].update(_flat(values))
    if sim is not None:  # the lab's ports (rig.yaml) are not the sim's: its named board links instead
        for node, board in SIM_BOARDS.items():
            if Path(str(own[node].get("port", ""))).parent != sim.device_dir:
                own[node]["port"] = str(sim.device_dir / board)
    return {node: {**shared, **values} for node, values in own.items()}


def _flat(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flat(value, f"{name}."))
        else:
            out[name] = value
    return out
