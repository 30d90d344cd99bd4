"""`airdamper tune --criterion hinf|lambda1`: the paper's job done on the real plant.

Without --identify-pa and --lambda, tune first finds the rig (estimation/identification_plan.py): a coarse
scan at the starting pressure up to the cam's limit, a preliminary fit, and identification pressures at
which the resonance lies inside the cam's range, each swept around its resonance. With them, the
identification sweeps are at the --identify-pa pressures over the --lambda list. Then: joint fit of the
identified rig -> the pressure in the controller's window that minimises the predicted peak (hinf) or Mt1 at
lambda = 1 (lambda1) -> commanded through the pressure controller as the nominal-terms target_zeta_a whose
inversion is that pressure -> a short verification sweep around the predicted peak -> tune.json and tune.png
(plus fit.json, fit.png and one run folder per sweep) in the output folder. Every sweep is `airdamper
sweep`'s (experiment/sweep.py). On the real rig the controller is left at the tuned setting.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from airdamper_rig.estimation.sweep_plan import DEFAULT_LAMBDAS, parse_lambdas
from airdamper_rig.experiment.sim_graph import start_sim_graph
from airdamper_rig.experiment.sweep import Sweep, SweepSettings
from airdamper_rig.runfolder import calibration_in_effect, utc_now, write_run_json

if TYPE_CHECKING:
    from airdamper_rig.bringup.graph import Graph

DEFAULT_IDENTIFY_PA = (2.0e5, 3.5e5)
START_PA = DEFAULT_IDENTIFY_PA[0]  # the starting setting of an identification that finds the rig
COARSE_REL_STD = 2e-3  # the estimator's fast default: a coarse scan only has to say where the response is
MAX_SCANS = 4


IDENTIFICATION_REL_STD = 3e-4  # mt1_std/mt1 per point: fit goals of issue 12 (0.03 % curves)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from airdamper_rig.cli.up import add_firmware_argument

    parser.add_argument(
        "--sim", action="store_true", help="bring up the whole graph against the simulated plant"
    )
    add_firmware_argument(parser)
    parser.add_argument(
        "--criterion", choices=("hinf", "lambda1"), required=True,
        help="hinf: minimise the peak of Mt1; lambda1: minimise Mt1 at the identified natural frequency",
    )  # fmt: skip
    parser.add_argument(
        "--params", type=Path, action="append", default=[],
        help="extra ROS parameter file(s) for the graph (after rig.yaml and sim.yaml)",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/tune-<timestamp>)")
    parser.add_argument(
        "--identify-pa", default=None,
        help="pressures [Pa abs] of the identification sweeps, comma-separated; the first is the starting "
        "setting (default: found by a coarse scan; with only --lambda given 200000,350000)",
    )  # fmt: skip
    parser.add_argument(
        "--lambda", dest="lambdas", default=None,
        help="nominal frequency ratios of the identification sweeps (list or START:STOP:STEP; default: "
        "around the resonance the coarse scan finds; with only --identify-pa given the default sweep's)",
    )  # fmt: skip
    parser.add_argument("--model", choices=("physical", "paper"), default="physical", help="damper model")
    parser.add_argument("--free", help="free parameters of the fit (default: see `airdamper fit --help`)")
    parser.add_argument("--verify-points", type=int, default=5, help="points of the verification sweep")
    parser.add_argument(
        "--target-rel-std",
        type=float,
        default=IDENTIFICATION_REL_STD,
        help="mt1_std/mt1 of each point of the identification and verification sweeps "
        f"(default {IDENTIFICATION_REL_STD:g}: the precision docs/identification.md's goals assume)",
    )
    parser.add_argument(
        "--verify-span",
        type=float,
        default=0.08,
        help="verification band: +/- this fraction of the peak frequency",
    )
    for option, default, text in (
        ("--real-time-factor", None, "sim only: plant speed relative to wall time"),
        ("--point-timeout", 120.0, "wall seconds to wait for one converged point"),
        ("--up-timeout", 180.0, "wall seconds to wait for the simulated graph to come up"),
        ("--settle-timeout", 180.0, "wall seconds to wait for the damper pressure to settle"),
    ):
        parser.add_argument(option, type=float, default=default, help=text)
    parser.add_argument("--no-record", action="store_true", help="do not record bags of the sweeps")


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.cli.sigterm import stop_on_sigterm
    from airdamper_rig.cli.up import check_firmware_argument

    try:
        firmware_error = check_firmware_argument(args)
        if firmware_error:
            raise ValueError(firmware_error)
        auto = args.identify_pa is None and args.lambdas is None
        pressures = _pressures(args.identify_pa or ",".join(f"{p:g}" for p in DEFAULT_IDENTIFY_PA))
        lambdas = parse_lambdas(args.lambdas or ",".join(str(v) for v in DEFAULT_LAMBDAS))
        if args.verify_points < 1 or not (math.isfinite(args.verify_span) and 0 < args.verify_span < 0.5):
            raise ValueError("--verify-points must be >= 1 and --verify-span in (0, 0.5)")
    except ValueError as exc:
        print(f"airdamper tune: {exc}", file=sys.stderr)
        return 2
    out = (args.out or Path("runs") / time.strftime("tune-%Y%m%d-%H%M%S")).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"airdamper tune: cannot create the run folder {out}: {exc.strerror}", file=sys.stderr)
        return 2
    stop_on_sigterm()
    return Tune(args, [] if auto else pressures, [] if auto else lambdas, out).execute()


def _pressures(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"--identify-pa must be comma-separated pressures > 0 [Pa abs], got {text!r}")
    return values


class TuneError(RuntimeError):
    """The experiment cannot go on (a pressure outside the window, no curve, a failed fit): one line."""


class PlanError(TuneError):
    """The requested experiment cannot work (bad input found once the controller's values are known)."""


class Tune:
    """One tuning run: graph (with --sim), identification sweeps, fit, plan, verification, outputs.
    Empty ``pressures`` and ``lambdas``: find the rig first (module docstring)."""

    def __init__(
        self,
        args: argparse.Namespace,
        pressures: list[float],
        lambdas: list[float],
        out: Path,
        graph: Graph | None = None,
    ) -> None:
        """``graph``: a graph already up (`airdamper commission`'s), used and left running."""
        self.args, self.pressures, self.lambdas, self.out = args, pressures, lambdas, out
        self.graph = graph
        self._owns_graph = graph is None
        self.started = utc_now()
        self.last_sweep: Sweep | None = None  # the newest sweep: the parameters and boards it saw
        self.finding: dict[str, Any] = {}  # how the rig was found (auto mode): scans and plan, for tune.json
        self.scans: list[Path] = []  # the coarse scans' run folders (auto mode)
        self.phases: dict[str, float] = {}  # phase -> wall seconds, in order
        self._phase_start = time.monotonic()

    def _phase(self, name: str) -> None:
        """The phase that just ended took the wall time since the previous one."""
        now = time.monotonic()
        self.phases[name] = round(now - self._phase_start, 2)
        self._phase_start = now

    def execute(self) -> int:
        status = 1
        self._write_run_json(None)
        try:
            status = self._execute()
            return status
        finally:
            self._write_run_json(status)
            if self.graph is not None and self._owns_graph:
                self.graph.stop()

    def _write_run_json(self, status: int | None) -> None:
        files = list(self.graph.params_files) if self.graph is not None else list(self.args.params)
        seen = self.last_sweep
        write_run_json(
            self.out,
            started=self.started,
            ended=None if status is None else utc_now(),
            params_files=files,
            calibration=calibration_in_effect(seen.parameters) if seen is not None else {},
            boards=seen.observer.boards if seen is not None else {},
            extra={"exit_status": status},
        )

    def _execute(self) -> int:
        try:
            if self.args.sim and self.graph is None:
                self.graph = start_sim_graph(
                    self.out,
                    self.args.params,
                    self.args.real_time_factor,
                    self.args.up_timeout,
                    firmware=self.args.firmware,
                )
                self._phase("graph start")
            return self._tune()
        except PlanError as exc:
            print(f"airdamper tune: {exc}", file=sys.stderr)
            return 2
        except (TuneError, TimeoutError, RuntimeError, ValueError, OSError) as exc:
            print(f"\nairdamper tune: {str(exc).splitlines()[0]}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print("\nairdamper tune: interrupted", file=sys.stderr)
            return 130

    def _tune(self) -> int:
        from airdamper_rig.cli.fit import load_curves
        from airdamper_rig.cli.fit import write_outputs as write_fit
        from airdamper_rig.estimation.identification import IdentificationError, fit_curves
        from airdamper_rig.model import tuning

        nominal, window, max_hz = self._controller()
        self._phase("controller parameters")
        free = None if self.args.free is None else [n.strip() for n in self.args.free.split(",") if n.strip()]
        if self.pressures:
            sweeps = self._given_experiment(nominal, window, free)
            start = None
        else:
            sweeps, start = self._find_the_rig(nominal, window, max_hz)
        folders = []
        for i, (p, lambdas) in enumerate(sweeps):
            folders.append(self._sweep(p, lambdas, f"identify-{i + 1}", nominal, window))
            self._phase(f"identify-{i + 1} sweep")
        try:
            curves = load_curves([f / "curve.csv" for f in folders], nominal)
            result = fit_curves(curves, nominal, model=self.args.model, free=free)
        except IdentificationError as exc:
            raise TuneError(f"identification failed: {exc}") from exc
        write_fit(result, self.out)
        self._phase("fit")
        start = start or curves[0]
        plan = tuning.plan_tuning(
            result.geometry, nominal, *window, start.operating_pressure_pa,
            criterion=self.args.criterion, model=self.args.model,
        )  # fmt: skip
        print(_plan_text(result, plan), file=sys.stderr)
        frequencies = tuning.verification_frequencies(
            plan, self.args.verify_points, self.args.verify_span, max_frequency_hz=max_hz
        )
        verify_lambdas = [round(f / nominal.natural_frequency_hz, 6) for f in frequencies]
        folder = self._sweep(
            plan.chosen.pressure_pa, verify_lambdas, "verify", nominal, window, plan.commanded_zeta_a
        )
        self._phase("verify sweep")
        tuned = load_curves([folder / "curve.csv"], nominal)[0] if (folder / "curve.csv").is_file() else None
        summary = tune_summary(result, plan, start, tuned, folders, folder)
        if self.finding:
            summary["identification"] = self.finding
        self._plot(result, plan, start, tuned)
        self._phase("outputs")
        summary["phases"] = phase_summary(self.phases, [*self.scans, *folders, folder])
        (self.out / "tune.json").write_text(json.dumps(summary, indent=2) + "\n")
        print(_summary_text(summary))
        print(_phases_text(summary["phases"]))
        print(f"run folder: {self.out}")
        return 0 if tuned is not None else 1

    def _given_experiment(
        self, nominal: Any, window: tuple[float, float], free: list[str] | None
    ) -> list[tuple[float, list[float]]]:
        """The --identify-pa x --lambda sweeps, refused (PlanError) before measuring when they cannot work."""
        from airdamper_rig.estimation.identification import IdentificationError, check_experiment

        outside = [p for p in self.pressures if not window[0] <= p <= window[1]]
        if outside:
            raise PlanError(
                f"--identify-pa {', '.join(f'{p:.6g}' for p in outside)} Pa outside the controller's window "
                f"[{window[0]:.6g}, {window[1]:.6g}] Pa abs"
            )
        try:  # refuse a plan whose free set the nominal rig's curves could not separate, before measuring
            check_experiment(
                [lam * nominal.natural_frequency_hz for lam in self.lambdas], self.pressures, nominal,
                model=self.args.model, free=free,
            )  # fmt: skip
        except IdentificationError as exc:
            raise PlanError(f"this experiment cannot identify the rig: {exc}") from exc
        return [(p, list(self.lambdas)) for p in self.pressures]

    def _find_the_rig(
        self, nominal: Any, window: tuple[float, float], max_hz: float
    ) -> tuple[list[tuple[float, list[float]]], Any]:
        """Coarse scans, preliminary fits and the identification plan (estimation/identification_plan.py): the
        sweeps (pressure, nominal lambdas) and the first scan's curve (the starting setting's)."""
        from airdamper_rig.cli.fit import load_curves
        from airdamper_rig.estimation import identification_plan as planning
        from airdamper_rig.estimation.identification import IdentificationError, fit_curves

        f1 = nominal.natural_frequency_hz
        top = max_hz * (1.0 - 1e-9) if math.isfinite(max_hz) else 2.0 * f1
        band = (planning.COARSE_LOW_RATIO * f1, top)
        coarse = [round(f / f1, 6) for f in planning.coarse_frequencies(*band)]
        pressure = min(max(START_PA, window[0]), window[1])
        scans: list[Any] = []
        curves: list[Any] = []
        for n in range(1, MAX_SCANS + 1):
            folder = self._sweep(
                pressure, coarse, f"scan-{n}", nominal, window, target_rel_std=COARSE_REL_STD
            )
            self.scans.append(folder)
            self._phase(f"scan-{n} sweep")
            curves.append(load_curves([folder / "curve.csv"], nominal)[0])
            scans.append(planning.locate_response(curves[-1]))
            print(f"scan-{n}: {_scan_text(scans[-1])}", file=sys.stderr)
            try:
                preliminary = fit_curves(curves, nominal, model=self.args.model)
            except IdentificationError as exc:
                raise TuneError(f"the coarse scan cannot be fitted: {exc}") from exc
            try:
                plan = planning.plan_identification(
                    preliminary.geometry, window, band, scans[0].pressure_pa, scans,
                    model=self.args.model,
                )  # fmt: skip
            except planning.UnidentifiableRigError as exc:
                raise TuneError(str(exc)) from exc
            if isinstance(plan, planning.NextScan):
                print(f"scan-{n + 1} at {plan.pressure_pa:.6g} Pa: {plan.reason}", file=sys.stderr)
                pressure = plan.pressure_pa
                continue
            self.finding = _finding(scans, plan, band)
            for i, sweep_plan in enumerate(plan):
                print(f"identify-{i + 1}: {_sweep_plan_text(sweep_plan)}", file=sys.stderr)
            return [(s.pressure_pa, [round(f / f1, 6) for f in s.frequencies_hz]) for s in plan], curves[0]
        raise TuneError(f"no identification plan after {MAX_SCANS} coarse scans")

    def _controller(self) -> tuple[Any, tuple[float, float], float]:
        """Nominal geometry and pressure window of the pressure controller, the cam's frequency limit."""
        from airdamper_rig.model.geometry import RigGeometry
        from airdamper_rig.rosclient import RosClient

        with RosClient("airdamper_tune") as client:
            values = client.dump_parameters("/pressure_controller", timeout_s=30.0)
            cam = client.dump_parameters("/cam_motor", timeout_s=30.0)
        window = (cast(float, values["pressure_min_pa"]), cast(float, values["pressure_max_pa"]))
        return RigGeometry.from_mapping(values), window, cast(float, cam.get("max_excitation_hz", math.inf))

    def _sweep(
        self,
        pressure_pa: float,
        lambdas: list[float],
        name: str,
        nominal: Any,
        window: tuple[float, float],
        zeta_a: float | None = None,
        *,
        target_rel_std: float | None = None,
    ) -> Path:
        """One `airdamper sweep` at ``pressure_pa`` (as a nominal target_zeta_a) into out/<name>, each point
        to ``target_rel_std`` (default --target-rel-std)."""
        from airdamper_rig.model.tuning import commanded_zeta_a

        target = commanded_zeta_a(nominal, pressure_pa, *window) if zeta_a is None else zeta_a
        folder = self.out / name
        folder.mkdir(parents=True, exist_ok=True)  # `airdamper sweep` would; Sweep itself expects the folder
        settings = SweepSettings(
            zeta_a=target,
            sim=self.args.sim,
            firmware=self.args.firmware,
            record=not self.args.no_record,
            target_rel_std=target_rel_std or self.args.target_rel_std,
            point_timeout_s=self.args.point_timeout,
            settle_timeout_s=self.args.settle_timeout,
        )
        print(
            f"{name}: sweep at {pressure_pa:.6g} Pa (target_zeta_a {target:.6g} in nominal terms)",
            file=sys.stderr,
        )
        self.last_sweep = Sweep(settings, lambdas, folder, graph=self.graph)
        status = self.last_sweep.execute()
        if status == 130:
            raise KeyboardInterrupt
        if not (folder / "curve.csv").is_file() and name != "verify":
            raise TuneError(f"{name}: the sweep gave no curve (exit {status}; see {folder})")
        return folder

    def _plot(self, result: Any, plan: Any, start: Any, tuned: Any) -> None:
        from airdamper_rig.model import tuning
        from airdamper_rig.report.identification_figures import plot_tune

        landscape = tuning.predict_over_window(
            result.geometry, plan.pressure_min_pa, plan.pressure_max_pa, plan.model
        )
        plot_tune(plan, result.geometry, landscape, start, tuned, self.out / "tune.png")


def _scan_text(scan: Any) -> str:
    where = {
        "inside": "peaks at",
        "above": "rises to the top of the band,",
        "below": "falls from the bottom,",
    }
    return f"at {scan.pressure_pa:.6g} Pa Mt1 {where[scan.where]} {scan.frequency_hz:.4g} Hz"


def _sweep_plan_text(plan: Any) -> str:
    f = plan.frequencies_hz
    where = "inside the cam's range" if plan.inside else "outside the cam's range: its flank"
    return (
        f"{plan.pressure_pa:.6g} Pa, resonance expected at {plan.predicted_peak_hz:.4g} Hz ({where}); "
        f"{len(f)} points {f[0]:.4g}-{f[-1]:.4g} Hz"
    )


def _finding(scans: list[Any], plan: list[Any], band: tuple[float, float]) -> dict[str, Any]:
    """tune.json's ``identification``: the coarse scans and the sweeps planned from them."""
    return {
        "mode": "found by coarse scans",
        "band_hz": list(band),
        "scans": [
            {"pressure_pa": s.pressure_pa, "where": s.where, "frequency_hz": s.frequency_hz} for s in scans
        ],
        "sweeps": [
            {
                "pressure_pa": p.pressure_pa,
                "predicted_peak_hz": p.predicted_peak_hz,
                "inside": p.inside,
                "frequencies_hz": list(p.frequencies_hz),
            }
            for p in plan
        ],
    }


def tune_summary(
    result: Any, plan: Any, start: Any, tuned: Any, identify: list[Path], verify: Path
) -> dict[str, Any]:
    """The tune.json object."""
    from dataclasses import asdict

    from airdamper_rig.model.tuning import measured_peak

    fit = result.as_dict()

    def peak(curve: Any) -> dict[str, Any] | None:
        return None if curve is None else asdict(measured_peak(curve.frequency_hz, curve.mt1))

    return {
        "criterion": plan.criterion,
        "model": plan.model,
        "pressure_pa": plan.chosen.pressure_pa,
        "commanded_target_zeta_a": plan.commanded_zeta_a,
        "pressure_window_pa": [plan.pressure_min_pa, plan.pressure_max_pa],
        "at_window_edge": plan.at_window_edge,
        "identified": {
            **{name: fit[name] for name in ("natural_frequency_hz", "system_damping_ratio", "k", "zeta_a")},
            "reference_pressure_pa": result.reference_pressure_pa,
            "free": list(result.free),
            "chi2_per_dof": result.chi2_per_dof,
            "implied": fit["implied"],
            "geometry": fit["identified_geometry"],
        },
        "tuned": {
            "k": plan.chosen.k,
            "zeta_a": plan.chosen.zeta_a,
            "predicted_peak": {"mt1": plan.chosen.peak_mt1, "frequency_hz": plan.chosen.peak_frequency_hz},
            "predicted_mt1_at_lambda1": plan.chosen.mt1_at_lambda1,
            "measured_peak": peak(tuned),
        },
        "start": {
            "pressure_pa": plan.start.pressure_pa,
            "k": plan.start.k,
            "zeta_a": plan.start.zeta_a,
            "predicted_peak": {"mt1": plan.start.peak_mt1, "frequency_hz": plan.start.peak_frequency_hz},
            "predicted_mt1_at_lambda1": plan.start.mt1_at_lambda1,
            "measured_peak": peak(start),
        },
        "runs": {"identify": [str(p) for p in identify], "verify": str(verify)},
    }


def phase_summary(wall_s: dict[str, float], sweeps: list[Path]) -> dict[str, Any]:
    """tune.json's "phases": wall seconds per phase, and per sweep (its timing.json) the plant seconds from
    its target change to the pressure landing and to its first point, and of the whole sweep (to its last
    point's window end)."""
    import csv

    per_sweep: dict[str, dict[str, float]] = {}
    for folder in sweeps:
        entry: dict[str, float] = {}
        timing = folder / "timing.json"
        if timing.is_file():
            data = json.loads(timing.read_text())
            entry = {k: data[k] for k in ("pressure_landed_s", "valve_limited_s", "first_point_s", "ratio")}
        curve = folder / "curve.csv"
        if curve.is_file() and timing.is_file():
            with open(curve) as f:
                ends = [float(r["t_end_s"]) for r in csv.DictReader(f)]
            starts = json.loads(timing.read_text()).get("changed_s", math.nan)
            entry["sweep_s"] = max(ends) - starts if ends else math.nan
        per_sweep[folder.name] = entry
    return {"wall_s": wall_s, "wall_total_s": round(sum(wall_s.values()), 2), "sweeps_plant_s": per_sweep}


def _phases_text(phases: dict[str, Any]) -> str:
    lines = [f"wall time {phases['wall_total_s']:.1f} s:"]
    lines += [f"  {name:24s} {seconds:7.1f} s" for name, seconds in phases["wall_s"].items()]
    for name, entry in phases["sweeps_plant_s"].items():
        if entry:
            lines.append(
                f"  {name}: pressure landed {entry['pressure_landed_s']:.2f} s after its target change "
                f"(valve-limited {entry['valve_limited_s']:.2f} s), first point at "
                f"{entry['first_point_s']:.2f} s (ratio to its limit {entry['ratio']:.2f}), sweep "
                f"{entry.get('sweep_s', math.nan):.1f} s of plant time"
            )
    return "\n".join(lines)


def _plan_text(result: Any, plan: Any) -> str:
    values = {name: e.value for name, e in result.parameters.items()}
    chosen, start = plan.chosen, plan.start
    return (
        f"identified: f1 = {values['natural_frequency_hz']:.5g} Hz, "
        f"zeta1 = {values['system_damping_ratio']:.4g}, k = {values['k']:.4g}, "
        f"zeta_a = {values['zeta_a']:.4g} at {result.reference_pressure_pa:.6g} Pa "
        f"(chi2/dof {result.chi2_per_dof:.3g})\n"
        f"chosen ({plan.criterion}): {chosen.pressure_pa:.6g} Pa, predicted peak {chosen.peak_mt1:.4f} "
        f"at {chosen.peak_frequency_hz:.4g} Hz (start {start.pressure_pa:.6g} Pa: {start.peak_mt1:.4f}); "
        f"commanded as target_zeta_a = {plan.commanded_zeta_a:.6g} (nominal terms)"
    )


def _summary_text(summary: dict[str, Any]) -> str:
    def measured(block: dict[str, Any]) -> str:
        m = block["measured_peak"]
        if m is None:
            return "not measured"
        edge = "" if m["interior"] else " (at the edge of the measured band)"
        return f"{m['mt1']:.4f} at {m['frequency_hz']:.4g} Hz{edge}"

    tuned, start = summary["tuned"], summary["start"]
    return "\n".join(
        [
            f"tuned ({summary['criterion']}): pressure {summary['pressure_pa']:.6g} Pa abs "
            f"(target_zeta_a {summary['commanded_target_zeta_a']:.5g} nominal; "
            f"identified k {tuned['k']:.4g}, zeta_a {tuned['zeta_a']:.4g})",
            f"  peak predicted {tuned['predicted_peak']['mt1']:.4f} at "
            f"{tuned['predicted_peak']['frequency_hz']:.4g} Hz, measured {measured(tuned)}",
            f"start: pressure {start['pressure_pa']:.6g} Pa abs",
            f"  peak predicted {start['predicted_peak']['mt1']:.4f} at "
            f"{start['predicted_peak']['frequency_hz']:.4g} Hz, measured {measured(start)}",
        ]
    )
