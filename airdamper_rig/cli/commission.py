"""`airdamper commission DIR [--sim] [--yes]`: from boards on USB to a calibrated, identified, tuned rig.

boards -> check -> calibrate (skipped when a valid calibration exists) -> identify and tune -> verify ->
report, each step recorded in DIR/commission.json: a rerun resumes where the last one stopped. DIR then holds
ports.yaml, calibration.yaml, fit.json, tune.json, tuned.yaml, report.md with its figures, and tune/ (every
sweep). Boards, check and calibration talk to the boards directly (the graph is not up); tune brings the
graph up on the ports file and the calibration. Afterwards the report gives the `airdamper up` command that
brings the commissioned rig up (commissioning/pipeline.py, docs/commissioning.md).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from airdamper_rig.cli.rig_access import AccessError, add_sim_arguments

COPIED = ("fit.json", "tune.json", "fit.png", "tune.png")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", type=Path, metavar="DIR", help="the commissioning folder (made, or resumed)")
    add_sim_arguments(parser)
    parser.add_argument(
        "--criterion", choices=("hinf", "lambda1"), default="hinf", help="tuning (default hinf)"
    )
    parser.add_argument(
        "--barometer-kpa", type=float, default=101.325, help="the barometer's reading [kPa abs]"
    )
    parser.add_argument("--verify-points", type=int, default=5, help="points of the verification sweep")
    parser.add_argument("--no-record", action="store_true", help="do not record bags of the sweeps")
    parser.add_argument(
        "--up-timeout", type=float, default=180.0, help="wall seconds for the graph to come up"
    )


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.cli.sigterm import stop_on_sigterm
    from airdamper_rig.commissioning.pipeline import CommissionState
    from airdamper_rig.runfolder import utc_now, write_run_json

    if args.yes and not args.sim:
        print(
            "airdamper commission: --yes needs --sim: on the real rig a person sets the gauges",
            file=sys.stderr,
        )
        return 2
    folder = args.dir.resolve()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        state = CommissionState.load(folder)
    except (OSError, ValueError) as exc:
        print(f"airdamper commission: {exc}", file=sys.stderr)
        return 2
    stop_on_sigterm()
    started, status = utc_now(), 1
    commission = Commission(args, folder, state)
    try:
        status = commission.execute()
    except KeyboardInterrupt:
        step = commission.step or "start"
        if step in state.steps or commission.step:
            state.mark(step, "interrupted")
        print(
            f"\nairdamper commission: interrupted in {step}: every board was sent STOP or the graph stopped "
            f"(cam stopped, valve closed); run the same command again to resume",
            file=sys.stderr,
        )
        status = 130
    finally:
        write_run_json(
            folder,
            started=started,
            ended=utc_now(),
            params_files=commission.params_files(),
            boards=commission.board_identities(),
            extra={"exit_status": status, "steps": state.steps},
        )
    return status


class StepFailedError(RuntimeError):
    """A step that cannot go on: its lines were printed; the run stops here."""


class Commission:
    def __init__(self, args: argparse.Namespace, folder: Path, state: Any) -> None:
        self.args, self.folder, self.state = args, folder, state
        self.step = ""
        self.sim: Any = None

    # ---- files ----------------------------------------------------------------------------------------
    @property
    def ports_file(self) -> Path:
        return self.folder / "ports.yaml"

    @property
    def calibration_file(self) -> Path:
        return self.folder / "calibration.yaml"

    def params_files(self, calibrated: bool = True) -> list[Path]:
        files = [*self.args.params]
        for path in (self.ports_file, *([self.calibration_file] if calibrated else [])):
            if path.is_file():
                files.append(path)
        return files

    def board_identities(self) -> dict[str, dict[str, Any]]:
        path = self.folder / "boards.json"
        try:
            nodes = json.loads(path.read_text()).get("nodes", {})
        except (OSError, ValueError):
            return {}
        return {n: {k: b.get(k) for k in ("kind", "name", "firmware", "port")} for n, b in nodes.items()}

    # ---- the run --------------------------------------------------------------------------------------
    def execute(self) -> int:
        from airdamper_rig.commissioning.calibration import CalibrationError
        from airdamper_rig.commissioning.session import SessionError

        try:
            board_steps = ("boards", "check", "calibrate")
            if all(self.state.done(s) for s in board_steps):
                for step in board_steps:
                    print(f"{step}: done in an earlier run", file=sys.stderr)
            else:
                self._on_the_boards()
            for step, action in (("tune", self._tune), ("verify", self._verify), ("report", self._report)):
                if self.state.done(step):
                    print(f"{step}: done in an earlier run", file=sys.stderr)
                    continue
                self.step = step
                action()
                self.state.mark(step, "done")
        except StepFailedError as exc:
            self.state.mark(self.step, "failed", reason=str(exc))
            print(f"airdamper commission: {self.step}: {exc}", file=sys.stderr)
            return 1
        except (AccessError, CalibrationError, SessionError, OSError, ValueError, RuntimeError) as exc:
            self.state.mark(self.step or "boards", "failed", reason=str(exc))
            print(f"airdamper commission: {self.step}: {str(exc).splitlines()[0]}", file=sys.stderr)
            return 1
        print(f"commissioned: {self.folder / 'report.md'}")
        return 0

    def _on_the_boards(self) -> None:
        """boards, check, calibrate: the boards talked to directly, on the sim's plant alone with --sim."""
        from airdamper_rig.cli.rig_access import Operator, SimOperator, SimRig

        if self.args.sim:
            self.sim = SimRig(self.folder / "sim", self.args.params, self.args.real_time_factor).start()
        operator = SimOperator(self.sim, self.args.yes) if self.sim is not None else Operator()
        try:
            for step, action in (
                ("boards", self._boards),
                ("check", self._check),
                ("calibrate", self._calibrate),
            ):
                if self.state.done(step):
                    print(f"{step}: done in an earlier run", file=sys.stderr)
                    continue
                self.step = step
                action(operator)
                self.state.forget_from(step)
                self.state.mark(step, "done")
        finally:
            if self.sim is not None:
                self.sim.close()
                self.sim = None

    def _boards(self, operator: Any) -> None:
        from airdamper_rig.cli.boards import discover, write_ports_file
        from airdamper_rig.commissioning.boards import PROBE_TIMEOUT_S

        found = discover(operator, self.sim, PROBE_TIMEOUT_S)
        print(found.report())
        (self.folder / "boards.json").write_text(json.dumps(found.as_dict(), indent=2) + "\n")
        if found.problems or not found.mapping.complete:
            for line in found.problems:
                print(f"airdamper commission: boards: {line}", file=sys.stderr)
            raise StepFailedError(f"{len(found.problems)} problem(s) with the boards (boards.json)")
        write_ports_file(self.ports_file, found)

    def _check(self, operator: Any, calibrated: bool = False) -> None:
        from airdamper_rig.cli.check import check
        from airdamper_rig.commissioning.pipeline import blocking_failures
        from airdamper_rig.commissioning.preflight import summary_line

        results = check(self.params_files(calibrated), self.sim, 1e3 * self.args.barometer_kpa)
        name = "check-calibrated.json" if calibrated else "check.json"
        doc = {"results": [r.as_dict() for r in results]}
        (self.folder / name).write_text(json.dumps(doc, indent=2) + "\n")
        print(summary_line(results))
        blocking = blocking_failures(doc["results"], before_calibration=not calibrated)
        if blocking:
            raise StepFailedError("; ".join(f"{r['part']} {r['name']}: {r['reason']}" for r in blocking))

    def _calibrate(self, operator: Any) -> None:
        from airdamper_rig.cli import calibrate
        from airdamper_rig.commissioning.pipeline import calibration_problems

        problems = self._calibration_problems(calibration_problems)
        if not problems:
            print(
                "calibrate: the calibration in calibration.yaml is valid for these boards: kept",
                file=sys.stderr,
            )
        else:
            print(f"calibrate: {'; '.join(problems)}", file=sys.stderr)
            parser = argparse.ArgumentParser()
            calibrate.add_arguments(parser)
            common = ["--file", str(self.calibration_file), "--barometer-kpa", repr(self.args.barometer_kpa)]
            for what in (["lvdt", "lvdt_base"], ["lvdt", "lvdt_sprung"], ["pressure"]):
                args = parser.parse_args([*what, *common])
                args.params, args.sim, args.yes = (
                    self.params_files(calibrated=False),
                    self.args.sim,
                    self.args.yes,
                )
                result = calibrate.calibrate(args, self.sim, operator)
                print(result.summary())
        self._check(operator, calibrated=True)

    def _calibration_problems(self, judge: Any) -> list[str]:
        import yaml

        if not self.calibration_file.is_file():
            return ["no calibration yet"]
        try:
            document = yaml.safe_load(self.calibration_file.read_text()) or {}
        except yaml.YAMLError:
            return ["calibration.yaml is not valid YAML"]
        boards = {
            n: {"port": b["port"], "idn": f"{b['kind']},{b['name']},{b['firmware']}"}
            for n, b in self.board_identities().items()
        }
        return list(judge(document, boards, time.time()))

    def _tune(self) -> None:
        from airdamper_rig.bringup.graph import Graph
        from airdamper_rig.cli import tune

        out = self.folder / "tune"
        out.mkdir(exist_ok=True)
        overrides: dict[str, dict[str, object]] = {}
        if self.args.sim and self.args.real_time_factor is not None:
            overrides["sim_plant"] = {"real_time_factor": float(self.args.real_time_factor)}
        graph = Graph(out, sim=self.args.sim, params_files=self.params_files(), overrides=overrides)
        parser = argparse.ArgumentParser()
        tune.add_arguments(parser)
        argv = [
            "--criterion",
            self.args.criterion,
            "--out",
            str(out),
            "--verify-points",
            str(self.args.verify_points),
        ]
        tune_args = parser.parse_args(
            argv + ["--sim"] * self.args.sim + ["--no-record"] * self.args.no_record
        )
        print(
            f"tune: bringing the graph up on {', '.join(p.name for p in self.params_files())}",
            file=sys.stderr,
        )
        try:
            graph.start()
            graph.wait_until_up(timeout_s=self.args.up_timeout)
            status = tune.Tune(tune_args, [], [], out, graph=graph).execute()
        finally:
            graph.stop()
        if status == 130:
            raise KeyboardInterrupt
        if status != 0 or not (out / "tune.json").is_file():
            raise StepFailedError(f"tune ended with exit {status} (see {out})")
        for name in COPIED:
            if (out / name).is_file():
                shutil.copy2(out / name, self.folder / name)

    def _verify(self) -> None:
        """The verification sweep against the identified model at its rows' pressures; tuned.yaml."""
        import yaml

        from airdamper_rig.commissioning.pipeline import verification
        from airdamper_rig.estimation.curve import read_curve_csv
        from airdamper_rig.estimation.identification import rig_frf
        from airdamper_rig.model.geometry import RigGeometry

        summary = json.loads((self.folder / "tune.json").read_text())
        identified = RigGeometry.from_mapping(summary["identified"]["geometry"])
        rows = read_curve_csv(self.folder / "tune" / "verify" / "curve.csv")
        measured = [(r["frequency_hz"], r["pressure_pa"], r["mt1"], r["mt1_std"]) for r in rows]
        predicted = [float(abs(rig_frf(identified, f, p, summary["model"]))) for f, p, _, _ in measured]
        result = verification(measured, predicted)
        doc = {
            **result.as_dict(),
            "pressure_pa": summary["pressure_pa"],
            "measured_peak": summary["tuned"]["measured_peak"],
            "predicted_peak": summary["tuned"]["predicted_peak"],
        }
        (self.folder / "verify.json").write_text(json.dumps(doc, indent=2) + "\n")
        tuned = {
            "pressure_controller": {"ros__parameters": {"target_zeta_a": summary["commanded_target_zeta_a"]}}
        }
        header = (
            f"# airdamper commission: the tuned setting ({summary['criterion']}: "
            f"{summary['pressure_pa']:.6g} Pa abs)\n"
        )
        (self.folder / "tuned.yaml").write_text(header + yaml.safe_dump(tuned))
        print(
            f"verify: {result.points} points within {100 * result.max_deviation:.3f} % of the identified fit"
        )

    def _report(self) -> None:
        from airdamper_rig.commissioning.pipeline import report_markdown
        from airdamper_rig.runfolder import write_text_atomically

        sections = [
            ("Boards", self._boards_text()),
            ("Pre-flight check", self._check_text()),
            ("Calibration", self._calibration_text()),
            ("Identification and tuning", self._tune_text()),
            ("Bring the commissioned rig up", self._up_text()),
        ]
        figures = [
            (c, n)
            for c, n in (
                ("fit: measured curves and the identified model", "fit.png"),
                ("tune: predicted peak over the window, start and tuned", "tune.png"),
            )
            if (self.folder / n).is_file()
        ]
        write_text_atomically(self.folder / "report.md", report_markdown(sections, figures))

    def _boards_text(self) -> str:
        doc = json.loads((self.folder / "boards.json").read_text())
        lines = ["| node | port | kind | name | firmware | mapped by |", "|---|---|---|---|---|---|"]
        for node, b in doc["nodes"].items():
            lines.append(
                f"| {node} | `{b['port']}` | {b['kind']} | {b['name']} | {b['firmware']} | {b['by']} |"
            )
        return "\n".join(lines)

    def _check_text(self) -> str:
        lines = []
        for name, title in (("check.json", "before calibration"), ("check-calibrated.json", "calibrated")):
            path = self.folder / name
            if not path.is_file():
                continue
            results = json.loads(path.read_text())["results"]
            counts = {lv: sum(r["level"] == lv for r in results) for lv in ("PASS", "WARN", "FAIL")}
            lines.append(f"- {title}: {counts['PASS']} PASS, {counts['WARN']} WARN, {counts['FAIL']} FAIL")
            lines += [
                f"  - {r['level']} {r['part']} {r['name']}: {r['reason']}"
                for r in results
                if r["level"] != "PASS"
            ]
        return "\n".join(lines) or "not run"

    def _calibration_text(self) -> str:
        import yaml

        doc = yaml.safe_load(self.calibration_file.read_text()) or {}
        lines = []
        for node, section in doc.items():
            values = section.get("ros__parameters", {})
            record = values.get("calibration", {})
            gain_std, intercept_std = (record.get(k, math.nan) for k in ("gain_std", "intercept_std"))
            made = f"({record.get('date')}, {record.get('board')})"
            if "meters_per_count" in values:
                lines.append(
                    f"- {node}: meters_per_count {values['meters_per_count']:.7g} +/- {gain_std:.2g}, "
                    f"offset_m {1e3 * values['offset_m']:.4f} +/- {1e3 * intercept_std:.4f} mm {made}"
                )
            elif "pa_per_count" in values:
                lines.append(
                    f"- {node}: pa_per_count {values['pa_per_count']:.6g} +/- {gain_std:.2g}, zero_pa "
                    f"{values['zero_pa']:.6g} +/- {intercept_std:.3g} Pa {made}"
                )
        return "\n".join(lines)

    def _tune_text(self) -> str:
        summary = json.loads((self.folder / "tune.json").read_text())
        fit = json.loads((self.folder / "fit.json").read_text())
        verify = json.loads((self.folder / "verify.json").read_text())
        ident = summary["identified"]
        lines = [
            f"- identified at {ident['reference_pressure_pa']:.6g} Pa: "
            + ", ".join(
                f"{n} {ident[n]['value']:.5g} +/- {ident[n]['std']:.2g}"
                for n in ("natural_frequency_hz", "system_damping_ratio", "k", "zeta_a")
            )
            + f" (chi2/dof {ident['chi2_per_dof']:.3g})",
        ]
        lines += [f"- {finding}" for finding in fit.get("findings", [])]
        tuned, start = summary["tuned"], summary["start"]
        predicted, measured = tuned["predicted_peak"], tuned.get("measured_peak")
        lines += [
            f"- tuned ({summary['criterion']}): {summary['pressure_pa']:.6g} Pa abs (target_zeta_a "
            f"{summary['commanded_target_zeta_a']:.5g} in nominal terms): predicted peak "
            f"{predicted['mt1']:.4f} at {predicted['frequency_hz']:.4g} Hz"
            + (f", measured {measured['mt1']:.4f} at {measured['frequency_hz']:.4g} Hz" if measured else ""),
            f"- at the starting {start['pressure_pa']:.6g} Pa the predicted peak was "
            f"{start['predicted_peak']['mt1']:.4f}",
            f"- verification: {verify['points']} points within {100 * verify['max_deviation']:.3f} % of the "
            f"identified model (largest {verify['max_z']:.2g} std)",
        ]
        return "\n".join(lines)

    def _up_text(self) -> str:
        files = " ".join(
            f"--params {p}"
            for p in [*self.args.params, self.ports_file, self.calibration_file, self.folder / "tuned.yaml"]
        )
        return f"```console\n$ airdamper up{' --sim' if self.args.sim else ''} {files}\n```"
