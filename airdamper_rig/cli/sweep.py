"""`airdamper sweep`: the paper's experiment in one command.

Sets target_zeta_a, waits for the damper pressure to land (not for the tank gas a fill warmed: the pressure
controller observes it and reports the damper's k and zeta_a as it acts), steps the cam through the lambda
list, moving on the moment the estimator's point for a step arrives, records a bag of the run, and writes
curve.csv, dwells.csv (every dwell, with the reason when it gave no point), curve.png, params.yaml,
timing.json (the pressure change and the way to the first point beside their physical limits) and a summary
(peak and lambda at peak against theory at the measured operating point) into the run folder. The stepping
logic is ROS-free: airdamper_rig.estimation.sweep_plan.
"""

from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from airdamper_rig import contract
from airdamper_rig.estimation.dwell import DwellRecord
from airdamper_rig.estimation.sweep_plan import (
    DEFAULT_LAMBDAS,
    LANDED_BAND,
    LANDED_WINDOW_S,
    NodeStarts,
    PressureChange,
    accepts_point,
    first_point_timing,
    matches,
    missing_reasons,
    parse_lambdas,
    pressure_settled,
    select_points,
    summary_text,
    target_rel_std_for,
    timing_text,
)
from airdamper_rig.runfolder import board_identities, calibration_in_effect, utc_now, write_run_json

__all__ = ["DEFAULT_LAMBDAS", "parse_lambdas", "summary_text"]
RECORDER_START_TIMEOUT_S = 30.0  # the recorder process's start to its subscriptions, on a loaded machine [s]
RECORDED_TOPICS = tuple(
    t.name
    for t in (
        contract.LVDT_BASE,
        contract.LVDT_SPRUNG,
        contract.CAM_JOINT_STATE,
        contract.DAMPER_PRESSURE,
        contract.DAMPER_PRESSURE_SETPOINT,
        contract.DAMPER_VALVE_COMMAND,
        contract.DAMPER_ZETA_A,
        contract.DAMPER_K,
        contract.TRANSMISSIBILITY_POINT,
        contract.TRANSMISSIBILITY_CURVE,
        contract.TRANSMISSIBILITY_DWELL,
        contract.SIM_GROUND_TRUTH,
        contract.CLOCK,
        contract.DIAGNOSTICS,
    )
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from airdamper_rig.cli.net import add_net_arguments
    from airdamper_rig.cli.up import add_firmware_argument

    parser.add_argument(
        "--sim", action="store_true", help="bring up the whole graph against the simulated plant"
    )
    add_firmware_argument(parser)
    add_net_arguments(parser)
    parser.add_argument(
        "--lambda",
        dest="lambdas",
        default=",".join(str(v) for v in DEFAULT_LAMBDAS),
        help="frequency ratios: list '0.8,1.0,1.2' or START:STOP:STEP (default 0.5-2.0)",
    )
    parser.add_argument(
        "--zeta-a", type=float, default=0.33, help="commanded air damping ratio (default 0.33)"
    )
    parser.add_argument(
        "--no-damper",
        action="store_true",
        help="the rig without the air damper (the paper's case (i)): the pressure controller is told "
        "(damper_attached false: no fill, valve closed), no pressure wait; --sim unhooks the sim plant's "
        "damper (plant.damper_attached false); on hardware the operator confirms it is detached",
    )
    parser.add_argument(
        "--yes",
        action="store_true",
        help="hardware: the operator has already (de)tached the damper as the sweep needs (no prompt)",
    )
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/sweep-<timestamp>)")
    parser.add_argument(
        "--params",
        type=Path,
        action="append",
        default=[],
        help="extra ROS parameter file(s) for the graph (after rig.yaml and sim.yaml)",
    )
    parser.add_argument(
        "--real-time-factor",
        type=float,
        default=None,
        help="sim only: plant speed relative to wall time (default: config/sim.yaml)",
    )
    parser.add_argument("--no-record", action="store_true", help="do not record a bag of the run")
    precision = parser.add_mutually_exclusive_group()
    precision.add_argument(
        "--target-rel-std",
        type=float,
        default=None,
        help="the estimator's target_rel_std for this sweep (a point is done at this mt1_std/mt1; it stays "
        "set, like target_zeta_a). Default: the estimator's own (config/rig.yaml: 2e-3, the fastest sweep); "
        "identification wants ~3e-4",
    )
    precision.add_argument(
        "--max-error",
        type=float,
        default=None,
        metavar="REL",
        help="every point within REL (relative, e.g. 1e-3) of the true Mt1 with 95 %% joint confidence: "
        "sets target_rel_std from REL and the number of points (17 points, 1e-3: 3.4e-4; about twice the "
        "plant time of the default sweep)",
    )
    parser.add_argument(
        "--point-timeout",
        type=float,
        default=120.0,
        help="wall seconds to wait for one converged point before giving up on it",
    )
    parser.add_argument(
        "--up-timeout",
        type=float,
        default=180.0,
        help="wall seconds to wait for the simulated graph to come up",
    )
    parser.add_argument(
        "--settle-timeout",
        type=float,
        default=180.0,
        help="wall seconds to wait for the damper pressure to settle",
    )


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.cli.net import apply_net_arguments
    from airdamper_rig.cli.up import check_firmware_argument

    apply_net_arguments(args)
    try:
        firmware_error = check_firmware_argument(args)
        if firmware_error:
            raise ValueError(firmware_error)
        lambdas = parse_lambdas(args.lambdas)
        if not (math.isfinite(args.zeta_a) and args.zeta_a > 0):
            raise ValueError(f"--zeta-a must be finite and > 0, got {args.zeta_a}")
        if args.max_error is not None:
            try:
                args.target_rel_std = target_rel_std_for(args.max_error, len(lambdas))
            except ValueError as exc:
                raise ValueError(f"--max-error: {exc}") from None
    except ValueError as exc:
        print(f"airdamper sweep: {exc}", file=sys.stderr)
        return 2
    out = args.out or Path("runs") / time.strftime("sweep-%Y%m%d-%H%M%S")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"airdamper sweep: cannot create the run folder {out}: {exc.strerror}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _interrupt)  # SIGTERM stops like Ctrl-C: cam off, graph down, partial curve
    return Sweep(args, lambdas, out.resolve()).execute()


def confirm_damper(attached: bool, assume_yes: bool, stream: Any = sys.stdin) -> None:
    """Hardware: the operator confirms the damper is attached/detached as the sweep needs (Enter), or has
    done so with ``assume_yes``. ValueError when nobody can be asked (no terminal) or they decline."""
    state = "hooked to the sprung mass" if attached else "unhooked from the sprung mass (case (i))"
    ask_operator(f"this sweep needs the damper {state}", assume_yes, stream)


def ask_operator(request: str, assume_yes: bool, stream: Any = sys.stdin) -> None:
    """Wait for the operator to do ``request`` and press Enter (skipped with ``assume_yes``); ValueError
    when there is no terminal to ask on or the input ends."""
    if assume_yes:
        return
    if not (hasattr(stream, "isatty") and stream.isatty()):
        raise ValueError(f"{request}: confirm with --yes (no terminal to ask on)")
    print(f"{request}. Press Enter when it is done (Ctrl-C to stop): ", end="", file=sys.stderr, flush=True)
    if stream.readline() == "":
        raise ValueError(f"{request}: no confirmation (end of input)")


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


@dataclass
class SweepObserver:
    """What the sweep hears from the graph: pressure, setpoint, transmissibility points and dwell records
    (callbacks run on the client's spin thread; ``arrived`` wakes the sweep the moment a point comes)."""

    pressure: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=2000))  # (stamp s, Pa)
    setpoint_pa: float = math.nan
    expected_setpoint_pa: float = math.nan
    points: list[dict[str, float]] = field(default_factory=list)
    dwells: list[DwellRecord] = field(default_factory=list)
    bad_dwell_messages: int = 0
    arrived: threading.Event = field(default_factory=threading.Event)
    starts: NodeStarts = field(default_factory=NodeStarts)
    boards: dict[str, dict[str, str]] = field(default_factory=dict)  # node -> its board's IDN (diagnostics)

    def expect_setpoint(self, setpoint_pa: float) -> None:
        """From now on, settle only on this setpoint and on pressure samples received after this call."""
        self.expected_setpoint_pa = setpoint_pa
        self.pressure.clear()

    def on_pressure(self, msg: Any) -> None:
        self.pressure.append((contract.stamp_s(msg.header.stamp), msg.fluid_pressure))

    def on_setpoint(self, msg: Any) -> None:
        self.setpoint_pa = msg.fluid_pressure

    def on_point(self, msg: Any) -> None:
        from airdamper_rig.nodes.transmissibility_msgs import msg_to_rows

        self.points.extend(msg_to_rows(msg))
        self.arrived.set()

    def on_dwell(self, msg: Any) -> None:
        try:
            self.dwells.append(DwellRecord.from_json(msg.data))
        except ValueError:
            self.bad_dwell_messages += 1
        self.arrived.set()

    def on_diagnostics(self, msg: Any) -> None:
        """Keep each hardware node's board identity (the board_idn value of its status)."""
        self.boards.update(board_identities(msg.status))

    def pressure_settled(self, window_s: float, rel_tol: float) -> bool:
        """True when all pressure samples of the last window_s (stamp time) are within rel_tol of setpoint."""
        if abs(self.setpoint_pa - self.expected_setpoint_pa) > 1e-3 * self.expected_setpoint_pa:
            return False  # the controller still publishes the previous setpoint
        return pressure_settled(list(self.pressure), self.setpoint_pa, window_s, rel_tol)

    def last_stamp_s(self) -> float:
        return self.pressure[-1][0] if self.pressure else math.nan


class Progress:
    """A one-line progress bar on a terminal, plain lines otherwise."""

    def __init__(self, total: int, stream: Any = sys.stderr) -> None:
        self.total, self.done, self.stream = total, 0, stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()

    def update(self, message: str, advance: bool = False) -> None:
        self.done += int(advance)
        width = 24
        filled = int(width * self.done / max(self.total, 1))
        line = f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} {message}"
        if self.tty:
            self.stream.write("\r" + line.ljust(100)[:120])
            if self.done == self.total and advance:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def start_sim_graph(
    out: Path,
    params_files: Sequence[Path],
    real_time_factor: float | None,
    up_timeout_s: float,
    damper_attached: bool = True,
    firmware: bool = False,
) -> Any:
    """Bring up the whole graph against the simulated plant (logs in out/logs) and wait until it is up;
    ``damper_attached`` False unhooks the sim plant's damper and tells the pressure controller; with
    ``firmware`` every board runs its firmware image (config/sim_firmware.yaml)."""
    from airdamper_rig.bringup.graph import Graph

    overrides: dict[str, dict[str, object]] = {"sim_plant": {}}
    if real_time_factor is not None:
        overrides["sim_plant"]["real_time_factor"] = float(real_time_factor)
    if not damper_attached:
        overrides["sim_plant"]["plant.damper_attached"] = False
        overrides["pressure_controller"] = {"damper_attached": False}
    graph = Graph(out, sim=True, firmware=firmware, params_files=list(params_files), overrides=overrides)
    print(f"starting the simulated graph (logs in {out / 'logs'}) ...", file=sys.stderr)
    try:
        graph.start()
        graph.wait_until_up(timeout_s=up_timeout_s)
    except BaseException:
        graph.stop()
        raise
    return graph


class Sweep:
    """One sweep run: optional sim graph and recorder, the measurement loop, the run-folder outputs.

    With ``graph`` (a sim graph already up, e.g. `airdamper tune`'s) the sweep uses it and leaves it running.
    """

    def __init__(
        self, args: argparse.Namespace, lambdas: Sequence[float], out: Path, graph: Any = None
    ) -> None:
        self.args, self.lambdas, self.out = args, list(lambdas), out
        self.observer = SweepObserver()
        self.recorder: subprocess.Popen | None = None
        self.graph: Any = graph
        self._owns_graph = graph is None
        self.restarts: list[str] = []  # measuring nodes that restarted mid-point (each point re-measured)
        self.plant_start_s = math.nan  # plant time when the sweep began changing the rig [s]
        self.rows: list[Any] = []  # the sweep's points (one per lambda), once written
        self.change: PressureChange | None = None  # the pressure change (None without the damper)
        self.parameters: dict[str, dict[str, object]] = {}  # every node's, dumped at the end
        self.started = utc_now()
        self._controller: dict[str, Any] = {}  # the pressure controller's parameters

    def execute(self) -> int:
        from airdamper_rig.rosclient import RosClient

        geometry = None
        status = 1
        self._write_run_json(None)  # a run killed on the way still says what it was
        try:
            if self.args.sim and self.graph is None:
                self.graph = start_sim_graph(
                    self.out,
                    self.args.params,
                    self.args.real_time_factor,
                    self.args.up_timeout,
                    damper_attached=not self.args.no_damper,
                    firmware=self.args.firmware,
                )
            with RosClient("airdamper_sweep") as client:
                self._subscribe(client)
                geometry = self._geometry(client)
                if not self.args.no_record:
                    self.recorder = self._start_recorder()
                    self._wait_for_recorder(client)
                try:
                    status = self._measure(client, geometry)
                    self._write_params(client)
                finally:
                    self._stop_cam(client)
                    self._wait_last_dwell(geometry)
        except (TimeoutError, RuntimeError, ValueError, OSError) as exc:
            print(f"\nairdamper sweep: {exc}", file=sys.stderr)
            status = 1
        except KeyboardInterrupt:
            print("\nairdamper sweep: interrupted", file=sys.stderr)
            status = 130
        finally:
            self._stop_recorder()
            self._write_run_json(status)
            if self.graph is not None and self._owns_graph:
                self.graph.stop()
        if self.observer.points and geometry is not None:
            self._write_outputs(geometry)
        return status

    def _write_run_json(self, status: int | None) -> None:
        """run.json (runfolder.py): the params files the graph runs on (only the --params files when the
        graph is not this sweep's), the calibration and the boards it heard of, the exit status."""
        files = list(self.graph.params_files) if self.graph is not None else list(self.args.params)
        write_run_json(
            self.out,
            started=self.started,
            ended=None if status is None else utc_now(),
            params_files=files,
            calibration=calibration_in_effect(self.parameters),
            boards=self.observer.boards,
            extra={"exit_status": status, "points": len(self.observer.points)},
        )

    # -- recorder ---------------------------------------------------------------------------------
    def _start_recorder(self) -> subprocess.Popen:
        from airdamper_rig.bringup.ament import resolve_executable

        bag = self.out / "bag"
        recorder = resolve_executable("bag_recorder")
        topics = "[" + ",".join(f"'{t}'" for t in RECORDED_TOPICS) + "]"
        sim_time = "true" if self.args.sim else "false"
        cmd = [
            *recorder.argv,
            "--ros-args",
            "-r",
            "__node:=sweep_recorder",
            "-p",
            f"output:={bag}",
            "-p",
            f"topics:={topics}",
            "-p",
            f"use_sim_time:={sim_time}",
        ]
        if bag.exists():
            raise ValueError(f"{bag} exists already: choose a new --out folder or remove it")
        print(f"recording to {bag}", file=sys.stderr)
        with open(self.out / "recorder.log", "wb") as log:
            return subprocess.Popen(
                cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=recorder.environment()
            )

    def _wait_for_recorder(self, client: Any) -> None:
        """The cam starts only once the recorder listens on every recorded topic: the bag holds the whole
        sweep (on a loaded machine the recorder can take seconds to start, and the first dwell was lost)."""
        try:
            client.wait_for_subscriber("sweep_recorder", RECORDED_TOPICS, RECORDER_START_TIMEOUT_S)
        except TimeoutError as exc:
            raise RuntimeError(f"bag recorder not ready: {exc} (see {self.out / 'recorder.log'})") from None

    def _stop_recorder(self) -> None:
        if self.recorder is None or self.recorder.poll() is not None:
            return
        self.recorder.send_signal(signal.SIGINT)
        try:
            self.recorder.wait(15)
        except subprocess.TimeoutExpired:
            self.recorder.kill()
            self.recorder.wait(5)

    # -- measurement ---------------------------------------------------------------------------------------
    def _subscribe(self, client: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import FluidPressure
        from std_msgs.msg import Float64MultiArray, String

        # 100 Hz each and only read by the waits (every 0.1-0.5 s): taken in bulk, not one wake-up a message
        client.subscribe_polled(contract.DAMPER_PRESSURE.name, FluidPressure, self.observer.on_pressure)
        client.subscribe_polled(
            contract.DAMPER_PRESSURE_SETPOINT.name, FluidPressure, self.observer.on_setpoint
        )
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        client.subscribe(
            contract.TRANSMISSIBILITY_POINT.name, Float64MultiArray, self.observer.on_point, reliable
        )
        client.subscribe(contract.TRANSMISSIBILITY_DWELL.name, String, self.observer.on_dwell, reliable)
        client.subscribe(contract.DIAGNOSTICS.name, DiagnosticArray, self.observer.on_diagnostics)

    def _geometry(self, client: Any) -> Any:
        from airdamper_rig.model.geometry import RigGeometry

        self._controller = client.dump_parameters("/pressure_controller", timeout_s=30.0)
        return RigGeometry.from_mapping(self._controller)

    def _set_damper(self, client: Any) -> None:
        """Tell the pressure controller whether the damper is attached (as this sweep needs), after checking
        the rig: the sim plant's read-only plant.damper_attached, or the operator on hardware."""
        attached = not self.args.no_damper
        if self.args.sim:
            plant = client.dump_parameters("/sim_plant", timeout_s=30.0).get("plant.damper_attached", True)
            if bool(plant) != attached:
                raise ValueError(
                    f"the sim plant's damper is {'attached' if plant else 'detached'} "
                    f"(plant.damper_attached {str(plant).lower()}, read-only): this sweep needs it "
                    f"{'attached' if attached else 'detached'}; start a graph with the other setting"
                )
        elif attached != bool(self._controller.get("damper_attached", True)) or not attached:
            confirm_damper(attached, self.args.yes)
        self._set_retrying(client, "/pressure_controller", "damper_attached", attached, "by the controller")

    def _measure(self, client: Any, geometry: Any) -> int:
        progress = Progress(len(self.lambdas))
        if self.args.target_rel_std is not None:
            reasons = client.set_parameters(
                "/transmissibility_estimator", {"target_rel_std": float(self.args.target_rel_std)}
            )
            if reasons[0]:
                raise ValueError(f"target_rel_std = {self.args.target_rel_std} refused: {reasons[0]}")
        pressure_before = self._pressure_before(progress)
        self.plant_start_s = self.observer.last_stamp_s()
        self._set_damper(client)
        if not self.args.no_damper:  # without the damper the pressure does not matter: nothing to wait for
            self._set_pressure(client, geometry, pressure_before, progress)
        missing = 0
        for lam in self.lambdas:
            frequency_hz = float(geometry.frequency_hz(lam))
            progress.update(f"lambda {lam:.3f} ({frequency_hz:.3f} Hz): measuring")
            point = self._measure_point(client, frequency_hz)
            if point is None:
                missing += 1
                progress.update(
                    f"lambda {lam:.3f}: no point in {self.args.point_timeout:.0f} s", advance=True
                )
            else:
                progress.update(
                    f"lambda {lam:.3f}: Mt1 {point['mt1']:.4f} +/- {point['mt1_std']:.1e}", advance=True
                )
        if missing:
            print(f"airdamper sweep: {missing} of {len(self.lambdas)} points missing", file=sys.stderr)
        if self.restarts:
            print(
                f"airdamper sweep: {len(self.restarts)} node restart(s) mid-point "
                f"({', '.join(self.restarts)}); each of those points was measured again after the restart",
                file=sys.stderr,
            )
        return 1 if missing else 0

    def _set_pressure(self, client: Any, geometry: Any, pressure_before: float, progress: Progress) -> None:
        """Command target_zeta_a and wait for the pressure to land (not for the tank gas: the controller
        reports the damper as it acts); the change, beside its valve-limited time, goes to timing.json."""
        from airdamper_rig.model.damper import pressure_for_zeta_a

        changed_s = self.observer.last_stamp_s()
        setpoint = float(pressure_for_zeta_a(geometry, self.args.zeta_a))
        self.observer.expect_setpoint(setpoint)
        reasons = client.set_parameters("/pressure_controller", {"target_zeta_a": float(self.args.zeta_a)})
        if reasons[0]:
            raise ValueError(f"target_zeta_a = {self.args.zeta_a} refused: {reasons[0]}")
        self._wait_pressure(progress)
        self.change = PressureChange(
            pressure_before,
            setpoint,
            changed_s,
            self.observer.last_stamp_s(),
            self._valve_limited_s(geometry, pressure_before, setpoint),
        )
        print(f"\n{self.change.describe()}", file=sys.stderr)

    @staticmethod
    def _stop_cam(client: Any) -> None:
        """Best effort, on every way out: never leave the cam running after a sweep."""
        try:
            client.set_parameters("/cam_motor", {"excitation_hz": 0.0}, timeout_s=5.0)
        except (TimeoutError, RuntimeError) as exc:
            print(f"airdamper sweep: could not stop the cam ({exc}); stop it by hand", file=sys.stderr)

    def _check_recorder(self) -> None:
        if self.recorder is not None and self.recorder.poll() is not None:
            raise RuntimeError(
                f"the bag recorder exited with code {self.recorder.returncode} "
                f"(see {self.out / 'recorder.log'})"
            )

    def _check_graph(self) -> None:
        """Give up at once when the supervised graph lost a node for good (no point in waiting on it).

        With AIRDAMPER_NET, NetError (exit 2) when the graph or the recorder is off the TLS profile.
        """
        from airdamper_rig.net.guard import check_started_process

        self._check_recorder()
        if self.recorder is not None:
            check_started_process(self.recorder.pid, "sweep_recorder")
        if self.graph is not None:
            self.graph.check_network()
        failed = getattr(getattr(self.graph, "supervisor", None), "failed", None)
        if failed:
            raise RuntimeError(
                "the graph lost node(s): "
                + "; ".join(f"{n}: {w}" for n, w in failed.items())
                + f" (logs in {self.out / 'logs'})"
            )

    def _pressure_before(self, progress: Progress, timeout_s: float = 30.0, span_s: float = 1.0) -> float:
        """The damper pressure before the sweep changes it: the median of ``span_s`` of samples (the
        transducer's noise and the tank ripple averaged out); NaN if none arrive in ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            samples = list(self.observer.pressure)
            if samples and samples[-1][0] - samples[0][0] >= span_s:
                return float(np.median([p for t, p in samples if t >= samples[-1][0] - span_s]))
            self._check_graph()
            progress.update("waiting for /damper/pressure")
            time.sleep(0.1)
        return self.observer.pressure[-1][1] if self.observer.pressure else math.nan

    def _valve_limited_s(self, geometry: Any, from_pa: float, to_pa: float) -> float:
        """The full-opening time of the controller's valve model from ``from_pa`` to ``to_pa`` [s] (0 for no
        change, NaN when the start is unknown)."""
        from airdamper_rig.control.pressure_loop import (
            PRESSURE_CONTROLLER_PARAMETERS,
            PressureControllerConfig,
        )
        from airdamper_rig.control.valve_transfer import full_opening_transfer

        if not math.isfinite(from_pa):
            return math.nan
        if abs(to_pa - from_pa) <= LANDED_BAND * to_pa:
            return 0.0
        config = PRESSURE_CONTROLLER_PARAMETERS.build(
            PressureControllerConfig.for_rig(geometry), self._controller
        )
        return full_opening_transfer(config.valve, from_pa, to_pa).time_s

    def _wait_pressure(self, progress: Progress) -> None:
        deadline = time.monotonic() + self.args.settle_timeout
        while not self.observer.pressure_settled(window_s=LANDED_WINDOW_S, rel_tol=LANDED_BAND):
            self._check_graph()
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"damper pressure did not settle to {self.observer.setpoint_pa:.6g} Pa "
                    f"(last {self._last_pressure():.6g} Pa) in {self.args.settle_timeout:.0f} s"
                )
            progress.update(f"pressure {self._last_pressure():.4g} Pa -> {self.observer.setpoint_pa:.4g} Pa")
            time.sleep(0.2)

    def _last_pressure(self) -> float:
        return self.observer.pressure[-1][1] if self.observer.pressure else math.nan

    def _measure_point(self, client: Any, frequency_hz: float) -> dict[str, float] | None:
        """Command the frequency and return its point the moment it arrives (None after point_timeout).

        A measuring node that (re)starts meanwhile spoils the point: its settings are set again and the
        point is measured anew, from a window that starts after the restart was seen.
        """
        self._poll_starts(client)
        self.observer.starts.take()  # a start before this step is not this step's business
        seen, not_before_s = len(self.observer.points), -math.inf
        self.observer.arrived.clear()
        self._command_frequency(client, frequency_hz)
        deadline = time.monotonic() + self.args.point_timeout
        while time.monotonic() < deadline:
            self._check_graph()
            self._poll_starts(client)
            restarted = self.observer.starts.take()
            if restarted:
                not_before_s = self.observer.last_stamp_s()
                seen = len(self.observer.points)
                self._after_restart(client, restarted, frequency_hz)
                deadline = time.monotonic() + self.args.point_timeout
                continue
            for point in self.observer.points[seen:]:
                if accepts_point(point, frequency_hz, not_before_s):
                    return point
            self.observer.arrived.wait(0.2)
            self.observer.arrived.clear()
        return None

    def _poll_starts(self, client: Any) -> None:
        """Feed the restart watch with the graph's /parameter_events publishers (one per node)."""
        infos = client.node.get_publishers_info_by_topic("/parameter_events")
        self.observer.starts.observe((info.node_name, bytes(info.endpoint_gid)) for info in infos)

    def _command_frequency(self, client: Any, frequency_hz: float) -> None:
        self._set_retrying(client, "/cam_motor", "excitation_hz", frequency_hz, "by cam_motor")

    def _after_restart(self, client: Any, restarted: list[str], frequency_hz: float) -> None:
        """Set the sweep's settings again on a graph where ``restarted`` nodes just came back (target_zeta_a,
        the estimator's target_rel_std when the sweep set it, excitation_hz), wait for the pressure when the
        damper side restarted, and say so."""
        self.restarts.extend(restarted)
        print(
            f"\nairdamper sweep: {', '.join(restarted)} restarted at {frequency_hz:.4g} Hz; "
            "setting target_zeta_a and excitation_hz again and measuring this point anew",
            file=sys.stderr,
        )
        after = "after a restart"
        if self.args.no_damper:
            self._set_retrying(client, "/pressure_controller", "damper_attached", False, after)
        else:
            self._set_retrying(client, "/pressure_controller", "target_zeta_a", self.args.zeta_a, after)
        if self.args.target_rel_std is not None and "transmissibility_estimator" in restarted:
            estimator = "/transmissibility_estimator"
            self._set_retrying(client, estimator, "target_rel_std", self.args.target_rel_std, after)
        if {"sim_plant", "pressure_controller"} & set(restarted) and not self.args.no_damper:
            self.observer.expect_setpoint(self.observer.expected_setpoint_pa)
            self._wait_pressure(Progress(1))
        self._set_retrying(client, "/cam_motor", "excitation_hz", frequency_hz, after)

    def _set_retrying(
        self, client: Any, node: str, name: str, value: float | bool, when: str, total_s: float = 60.0
    ) -> None:
        """Set one parameter on a node that may die or restart meanwhile: a request in flight when the
        process dies, or sent to a dead process's service before discovery drops it, is never answered, so
        ask again (5 s each) until ``total_s``. A refusal is a ValueError naming ``when``."""
        deadline = time.monotonic() + total_s
        while True:
            try:
                typed = value if isinstance(value, bool) else float(value)
                reasons = client.set_parameters(node, {name: typed}, timeout_s=5.0)
                break
            except TimeoutError:
                self._check_graph()
                if time.monotonic() > deadline:
                    raise
        if reasons[0]:
            raise ValueError(f"{name} = {value:.4g} refused {when}: {reasons[0]}")

    def _wait_last_dwell(self, geometry: Any, timeout_s: float = 5.0) -> None:
        """After the cam stopped: give the estimator a moment to close and publish the last dwell."""
        if not self.observer.points:
            return
        deadline = time.monotonic() + timeout_s
        last_hz = float(geometry.frequency_hz(self.lambdas[-1]))
        while time.monotonic() < deadline:
            if any(matches(d.frequency_hz, last_hz) for d in self.observer.dwells):
                return
            time.sleep(0.1)

    # -- outputs -------------------------------------------------------------------------------------------
    def _write_timing(self, geometry: Any) -> None:
        """timing.json: the pressure change and the way from it to the first point (sweep_plan)."""
        import json

        if self.change is None:
            return
        first_hz = float(geometry.frequency_hz(self.lambdas[0]))
        first = next((d for d in self.observer.dwells if d.point and matches(d.frequency_hz, first_hz)), None)
        timing = first_point_timing(self.change, first)
        (self.out / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
        if math.isfinite(timing["first_point_s"]):
            print(
                f"first point {timing['first_point_s']:.2f} s after the target change; physical limit "
                f"(valve-limited step + the point's settle and minimum window) "
                f"{timing['first_point_limit_s']:.2f} s; ratio {timing['ratio']:.2f}"
            )

    def _write_params(self, client: Any) -> None:
        import yaml

        from airdamper_rig.bringup.graph import graph_nodes

        for name in [spec.name for spec in graph_nodes(sim=self.args.sim)]:
            try:
                self.parameters[name] = client.dump_parameters(f"/{name}", timeout_s=5.0)
            except TimeoutError:
                continue
        dump = {name: {"ros__parameters": values} for name, values in self.parameters.items()}
        (self.out / "params.yaml").write_text(yaml.safe_dump(dump, sort_keys=False))

    def _write_outputs(self, geometry: Any) -> None:
        from airdamper_rig.estimation.curve import TransmissibilityPoint, write_curve_csv
        from airdamper_rig.estimation.dwell import write_dwells_csv
        from airdamper_rig.estimation.frf_files import run_id_lines, write_frf_csv, write_frf_uff
        from airdamper_rig.estimation.plot import plot_curve

        rows = select_points(self.lambdas, self.observer.points)
        points = [TransmissibilityPoint.from_row(r) for r in rows]
        self.rows = rows
        write_curve_csv(points, self.out / "curve.csv")
        write_dwells_csv(self.observer.dwells, self.out / "dwells.csv")
        self._write_timing(geometry)
        title = (
            "Sweep without the damper (case (i))"
            if self.args.no_damper
            else f"Sweep at target zeta_a = {self.args.zeta_a:g}"
        )
        plot_curve(points, geometry, self.out / "curve.png", title=title)
        write_frf_csv(points, self.out / "frf.csv")
        if len(points) >= 2:
            lines = run_id_lines(title.lower(), geometry, rows, self.out.name)
            write_frf_uff(points, self.out / "frf.uff", lines)
        print(summary_text(points, geometry))
        timing = timing_text(self.observer.dwells)
        if timing:
            print(timing)
        missing = missing_reasons(self.lambdas, geometry.natural_frequency_hz, rows, self.observer.dwells)
        for lam, why in missing.items():
            print(f"no point at lambda {lam:.3f}: {why}")
        print(f"run folder: {self.out} (dwells.csv: every dwell, with the reason when it gave no point)")
