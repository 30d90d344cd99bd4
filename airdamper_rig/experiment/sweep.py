"""The sweep engine: one `airdamper sweep` run on a graph, from the pressure change to the run folder.

Sets target_zeta_a, waits for the damper pressure to land (not for the tank gas a fill warmed: the pressure
controller observes it and reports the damper's k and zeta_a as it acts), steps the cam through the lambda
list, moving on the moment the estimator's point for a step arrives, records a bag of the run, and writes
curve.csv, dwells.csv (every dwell, with the reason when it gave no point), curve.png, params.yaml,
timing.json (the pressure change and the way to the first point beside their physical limits) and a summary
(peak and lambda at peak against theory at the measured operating point) into the run folder. The stepping
decisions are ROS-free: airdamper_rig.estimation.sweep_plan. ``cli/sweep.py`` parses the arguments into a
:class:`SweepSettings`; `airdamper tune` and `airdamper campaign` run their sweeps through this class too.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from airdamper_rig import contract
from airdamper_rig.estimation.sweep_plan import (
    LANDED_BAND,
    LANDED_WINDOW_S,
    PressureChange,
    accepts_point,
    first_point_timing,
    matches,
    missing_reasons,
    select_points,
    summary_text,
    timing_text,
)
from airdamper_rig.experiment.observer import SweepObserver
from airdamper_rig.experiment.operator import confirm_damper
from airdamper_rig.experiment.progress import Progress
from airdamper_rig.experiment.recorder import RunRecorder
from airdamper_rig.experiment.sim_graph import start_sim_graph
from airdamper_rig.runfolder import calibration_in_effect, utc_now, write_run_json

if TYPE_CHECKING:
    from airdamper_rig.bringup.graph import Graph
    from airdamper_rig.model.geometry import RigGeometry
    from airdamper_rig.parameters import ParameterValue
    from airdamper_rig.rosclient import RosClient

PARAMETER_VALUE = float | bool  # what the sweep sets on a node


@dataclass(frozen=True)
class SweepSettings:
    """How one sweep runs (the options of `airdamper sweep`; timeouts are wall seconds)."""

    zeta_a: float = 0.33  # commanded air damping ratio
    sim: bool = False  # against the simulated plant (a graph of its own unless one is given)
    firmware: bool = False  # sim: every board runs its firmware image
    no_damper: bool = False  # the rig without the air damper (case (i))
    assume_yes: bool = False  # hardware: the operator has (de)tached the damper already
    params_files: tuple[Path, ...] = ()  # extra ROS parameter files for a graph of its own
    real_time_factor: float | None = None  # sim: plant speed relative to wall time (None: config/sim.yaml)
    record: bool = True  # record a bag of the run
    target_rel_std: float | None = None  # the estimator's target_rel_std for this sweep (None: its own)
    point_timeout_s: float = 120.0  # for one converged point
    up_timeout_s: float = 180.0  # for a graph of its own to come up
    settle_timeout_s: float = 180.0  # for the damper pressure to settle


class Sweep:
    """One sweep run: optional sim graph and recorder, the measurement loop, the run-folder outputs.

    With ``graph`` (a sim graph already up, e.g. `airdamper tune`'s) the sweep uses it and leaves it running.
    """

    def __init__(
        self, settings: SweepSettings, lambdas: Sequence[float], out: Path, graph: Graph | None = None
    ) -> None:
        self.settings, self.lambdas, self.out = settings, list(lambdas), out
        self.observer = SweepObserver()
        self.recorder: RunRecorder | None = None
        self.graph = graph
        self._owns_graph = graph is None
        self.restarts: list[str] = []  # measuring nodes that restarted mid-point (each point re-measured)
        self.plant_start_s = math.nan  # plant time when the sweep began changing the rig [s]
        self.rows: list[Mapping[str, float]] = []  # the sweep's points (one per lambda), once written
        self.change: PressureChange | None = None  # the pressure change (None without the damper)
        self.parameters: dict[str, dict[str, object]] = {}  # every node's, dumped at the end
        self.started = utc_now()
        self._controller: dict[str, object] = {}  # the pressure controller's parameters

    def execute(self) -> int:
        """Run the sweep; 0 when every point came, 1 otherwise, 130 when interrupted."""
        from airdamper_rig.rosclient import RosClient

        geometry = None
        status = 1
        self._write_run_json(None)  # a run killed on the way still says what it was
        try:
            if self.settings.sim and self.graph is None:
                self.graph = start_sim_graph(
                    self.out,
                    self.settings.params_files,
                    self.settings.real_time_factor,
                    self.settings.up_timeout_s,
                    damper_attached=not self.settings.no_damper,
                    firmware=self.settings.firmware,
                )
            with RosClient("airdamper_sweep") as client:
                self._subscribe(client)
                geometry = self._geometry(client)
                if self.settings.record:
                    self.recorder = RunRecorder(self.out, sim_time=self.settings.sim)
                    self.recorder.start()
                    self.recorder.wait_until_listening(client)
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
            if self.recorder is not None:
                self.recorder.stop()
            self._write_run_json(status)
            if self.graph is not None and self._owns_graph:
                self.graph.stop()
        if self.observer.points and geometry is not None:
            self._write_outputs(geometry)
        return status

    def _write_run_json(self, status: int | None) -> None:
        """run.json (runfolder.py): the params files the graph runs on (only the --params files when the
        graph is not this sweep's), the calibration and the boards it heard of, the exit status."""
        files = list(self.graph.params_files) if self.graph is not None else list(self.settings.params_files)
        write_run_json(
            self.out,
            started=self.started,
            ended=None if status is None else utc_now(),
            params_files=files,
            calibration=calibration_in_effect(self.parameters),
            boards=self.observer.boards,
            extra={"exit_status": status, "points": len(self.observer.points)},
        )

    # -- measurement ---------------------------------------------------------------------------------------
    def _subscribe(self, client: RosClient) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import FluidPressure
        from std_msgs.msg import Float64MultiArray, String

        observer = self.observer
        # 100 Hz each and only read by the waits (every 0.1-0.5 s): taken in bulk, not one wake-up a message
        client.subscribe_polled(contract.DAMPER_PRESSURE.name, FluidPressure, observer.on_pressure)
        client.subscribe_polled(contract.DAMPER_PRESSURE_SETPOINT.name, FluidPressure, observer.on_setpoint)
        point, dwell = contract.TRANSMISSIBILITY_POINT, contract.TRANSMISSIBILITY_DWELL
        client.subscribe(point.name, Float64MultiArray, observer.on_point, point.qos)
        client.subscribe(dwell.name, String, observer.on_dwell, dwell.qos)
        client.subscribe(contract.DIAGNOSTICS.name, DiagnosticArray, observer.on_diagnostics)

    def _geometry(self, client: RosClient) -> RigGeometry:
        from airdamper_rig.model.geometry import RigGeometry

        self._controller = client.dump_parameters("/pressure_controller", timeout_s=30.0)
        return RigGeometry.from_mapping(self._controller)

    def _set_damper(self, client: RosClient) -> None:
        """Tell the pressure controller whether the damper is attached (as this sweep needs), after checking
        the rig: the sim plant's read-only plant.damper_attached, or the operator on hardware."""
        attached = not self.settings.no_damper
        if self.settings.sim:
            plant = client.dump_parameters("/sim_plant", timeout_s=30.0).get("plant.damper_attached", True)
            if bool(plant) != attached:
                raise ValueError(
                    f"the sim plant's damper is {'attached' if plant else 'detached'} "
                    f"(plant.damper_attached {str(plant).lower()}, read-only): this sweep needs it "
                    f"{'attached' if attached else 'detached'}; start a graph with the other setting"
                )
        elif attached != bool(self._controller.get("damper_attached", True)) or not attached:
            confirm_damper(attached, self.settings.assume_yes)
        self._set_retrying(client, "/pressure_controller", "damper_attached", attached, "by the controller")

    def _measure(self, client: RosClient, geometry: RigGeometry) -> int:
        progress = Progress(len(self.lambdas))
        target_rel_std = self.settings.target_rel_std
        if target_rel_std is not None:
            reasons = client.set_parameters(
                "/transmissibility_estimator", {"target_rel_std": float(target_rel_std)}
            )
            if reasons[0]:
                raise ValueError(f"target_rel_std = {target_rel_std} refused: {reasons[0]}")
        pressure_before = self._pressure_before(progress)
        self.plant_start_s = self.observer.last_stamp_s()
        self._set_damper(client)
        if not self.settings.no_damper:  # without the damper the pressure does not matter: no wait
            self._set_pressure(client, geometry, pressure_before, progress)
        missing = 0
        for lam in self.lambdas:
            frequency_hz = float(geometry.frequency_hz(lam))
            progress.update(f"lambda {lam:.3f} ({frequency_hz:.3f} Hz): measuring")
            point = self._measure_point(client, frequency_hz)
            if point is None:
                missing += 1
                progress.update(
                    f"lambda {lam:.3f}: no point in {self.settings.point_timeout_s:.0f} s", advance=True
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

    def _set_pressure(
        self, client: RosClient, geometry: RigGeometry, pressure_before: float, progress: Progress
    ) -> None:
        """Command target_zeta_a and wait for the pressure to land (not for the tank gas: the controller
        reports the damper as it acts); the change, beside its valve-limited time, goes to timing.json."""
        from airdamper_rig.model.damper import pressure_for_zeta_a

        changed_s = self.observer.last_stamp_s()
        setpoint = float(pressure_for_zeta_a(geometry, self.settings.zeta_a))
        self.observer.expect_setpoint(setpoint)
        zeta_a = float(self.settings.zeta_a)
        reasons = client.set_parameters("/pressure_controller", {"target_zeta_a": zeta_a})
        if reasons[0]:
            raise ValueError(f"target_zeta_a = {self.settings.zeta_a} refused: {reasons[0]}")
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
    def _stop_cam(client: RosClient) -> None:
        """Best effort, on every way out: never leave the cam running after a sweep."""
        try:
            client.set_parameters("/cam_motor", {"excitation_hz": 0.0}, timeout_s=5.0)
        except (TimeoutError, RuntimeError) as exc:
            print(f"airdamper sweep: could not stop the cam ({exc}); stop it by hand", file=sys.stderr)

    def _check_graph(self) -> None:
        """Give up at once when the recorder exited or the supervised graph lost a node for good (no point
        in waiting on it). With AIRDAMPER_NET, NetError (exit 2) when either is off the TLS profile."""
        if self.recorder is not None:
            self.recorder.check()
        if self.graph is None:
            return
        self.graph.check_network()
        failed = self.graph.supervisor.failed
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
        return self.observer.last_pressure_pa()

    def _valve_limited_s(self, geometry: RigGeometry, from_pa: float, to_pa: float) -> float:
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
        # a dump holds the values the controller declared from its table: ParameterValues
        declared = cast("Mapping[str, ParameterValue]", self._controller)
        config = PRESSURE_CONTROLLER_PARAMETERS.build(PressureControllerConfig.for_rig(geometry), declared)
        return full_opening_transfer(config.valve, from_pa, to_pa).time_s

    def _wait_pressure(self, progress: Progress) -> None:
        timeout_s = self.settings.settle_timeout_s
        deadline = time.monotonic() + timeout_s
        while not self.observer.pressure_settled(window_s=LANDED_WINDOW_S, rel_tol=LANDED_BAND):
            self._check_graph()
            if self.observer.pressure_fault:  # latched: no waiting makes it settle
                raise RuntimeError(f"the pressure controller latched a fault: {self.observer.pressure_fault}")
            last_pa, setpoint_pa = self.observer.last_pressure_pa(), self.observer.setpoint_pa
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"damper pressure did not settle to {setpoint_pa:.6g} Pa "
                    f"(last {last_pa:.6g} Pa) in {timeout_s:.0f} s"
                )
            progress.update(f"pressure {last_pa:.4g} Pa -> {setpoint_pa:.4g} Pa")
            time.sleep(0.2)

    def _measure_point(self, client: RosClient, frequency_hz: float) -> dict[str, float] | None:
        """Command the frequency and return its point the moment it arrives (None after point_timeout).

        A measuring node that (re)starts meanwhile spoils the point: its settings are set again and the
        point is measured anew, from a window that starts after the restart was seen.
        """
        self._poll_starts(client)
        self.observer.starts.take()  # a start before this step is not this step's business
        seen, not_before_s = len(self.observer.points), -math.inf
        self.observer.arrived.clear()
        self._command_frequency(client, frequency_hz)
        deadline = time.monotonic() + self.settings.point_timeout_s
        while time.monotonic() < deadline:
            self._check_graph()
            self._poll_starts(client)
            restarted = self.observer.starts.take()
            if restarted:
                not_before_s = self.observer.last_stamp_s()
                seen = len(self.observer.points)
                self._after_restart(client, restarted, frequency_hz)
                deadline = time.monotonic() + self.settings.point_timeout_s
                continue
            for point in self.observer.points[seen:]:
                if accepts_point(point, frequency_hz, not_before_s):
                    return point
            self.observer.arrived.wait(0.2)
            self.observer.arrived.clear()
        return None

    def _poll_starts(self, client: RosClient) -> None:
        """Feed the restart watch with the graph's /parameter_events publishers (one per node)."""
        self.observer.starts.observe(client.publishers_of("/parameter_events"))

    def _command_frequency(self, client: RosClient, frequency_hz: float) -> None:
        self._set_retrying(client, "/cam_motor", "excitation_hz", frequency_hz, "by cam_motor")

    def _after_restart(self, client: RosClient, restarted: list[str], frequency_hz: float) -> None:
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
        controller = "/pressure_controller"
        if self.settings.no_damper:
            self._set_retrying(client, controller, "damper_attached", False, after)
        else:
            self._set_retrying(client, controller, "target_zeta_a", self.settings.zeta_a, after)
        target_rel_std = self.settings.target_rel_std
        if target_rel_std is not None and "transmissibility_estimator" in restarted:
            self._set_retrying(client, "/transmissibility_estimator", "target_rel_std", target_rel_std, after)
        if {"sim_plant", "pressure_controller"} & set(restarted) and not self.settings.no_damper:
            self.observer.expect_setpoint(self.observer.expected_setpoint_pa)
            self._wait_pressure(Progress(1))
        self._set_retrying(client, "/cam_motor", "excitation_hz", frequency_hz, after)

    def _set_retrying(
        self,
        client: RosClient,
        node: str,
        name: str,
        value: PARAMETER_VALUE,
        when: str,
        total_s: float = 60.0,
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

    def _wait_last_dwell(self, geometry: RigGeometry, timeout_s: float = 5.0) -> None:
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
    def _write_timing(self, geometry: RigGeometry) -> None:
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

    def _write_params(self, client: RosClient) -> None:
        import yaml

        from airdamper_rig.bringup.graph import graph_nodes

        for name in [spec.name for spec in graph_nodes(sim=self.settings.sim)]:
            try:
                self.parameters[name] = client.dump_parameters(f"/{name}", timeout_s=5.0)
            except TimeoutError:
                continue
        dump = {name: {"ros__parameters": values} for name, values in self.parameters.items()}
        (self.out / "params.yaml").write_text(yaml.safe_dump(dump, sort_keys=False))

    def _write_outputs(self, geometry: RigGeometry) -> None:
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
            if self.settings.no_damper
            else f"Sweep at target zeta_a = {self.settings.zeta_a:g}"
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
