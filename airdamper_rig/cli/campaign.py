"""`airdamper campaign FILE [--sim]`: the sweeps of a campaign file, one after another, into one run folder.

Each sweep is an `airdamper sweep` (its pressure wait included) in a sub-folder; consecutive
sweeps on the same rig share one graph (--sim: a new graph for each rig; on the real rig the operator changes
it when asked). campaign.json records each finished sweep, so running the same command again resumes an
interrupted campaign. At the end: campaign.csv, campaign.png, campaign_summary.json, the family's summary
and, for the sweeps that name a paper table, the paper's Tables 4-6 beside this project's theory and
measurement. The planning and the tables are pure: estimation/campaign_plan.py, campaign_results.py.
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

from airdamper_rig.estimation.campaign_plan import Campaign, CampaignError, CampaignState, SweepSpec


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from airdamper_rig.cli.net import add_net_arguments

    parser.add_argument(
        "file", type=Path, metavar="FILE", help="campaign YAML (e.g. config/campaigns/paper.yaml)"
    )
    parser.add_argument("--sim", action="store_true", help="run it on the simulated plant (a graph per rig)")
    add_net_arguments(parser)
    parser.add_argument(
        "--out", type=Path, default=None,
        help="run folder (default runs/campaign-<name>-<timestamp>); an existing one is resumed",
    )  # fmt: skip
    parser.add_argument(
        "--real-time-factor", type=float, default=None, help="sim only: plant speed relative to wall time"
    )
    parser.add_argument("--no-record", action="store_true", help="record no bags")
    parser.add_argument(
        "--yes", action="store_true", help="hardware: the rig is already as each sweep needs it (no prompts)"
    )
    parser.add_argument("--point-timeout", type=float, default=120.0, help="wall seconds per point")
    parser.add_argument(
        "--up-timeout", type=float, default=180.0, help="wall seconds for a sim graph to come up"
    )
    parser.add_argument(
        "--settle-timeout", type=float, default=180.0, help="wall seconds for a pressure change"
    )


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.cli.net import apply_net_arguments
    from airdamper_rig.cli.sigterm import stop_on_sigterm
    from airdamper_rig.estimation.campaign_plan import load_campaign

    apply_net_arguments(args)
    try:
        campaign = load_campaign(args.file)
        out = (args.out or Path("runs") / time.strftime(f"campaign-{campaign.name}-%Y%m%d-%H%M%S")).resolve()
        out.mkdir(parents=True, exist_ok=True)
        state = CampaignState.open(out, campaign)
    except CampaignError as exc:
        print(f"airdamper campaign: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"airdamper campaign: cannot use the run folder: {exc.strerror}", file=sys.stderr)
        return 2
    if not (out / "campaign.yaml").exists():
        shutil.copyfile(args.file, out / "campaign.yaml")
    stop_on_sigterm()  # what is finished is kept
    return CampaignRun(args, campaign, out, state).execute()


class CampaignRun:
    """One invocation: the unfinished sweeps, rig by rig, then the outputs of every finished sweep."""

    def __init__(self, args: argparse.Namespace, campaign: Campaign, out: Path, state: CampaignState) -> None:
        self.args, self.campaign, self.out, self.state = args, campaign, out, state
        self.incomplete: list[str] = []
        self.started = time.monotonic()

    def execute(self) -> int:
        status = 0
        try:
            for number, segment in enumerate(self.campaign.segments(), start=1):
                self._segment(number, segment)
        except KeyboardInterrupt:
            print("\nairdamper campaign: interrupted; run the same command again to resume", file=sys.stderr)
            status = 130
        except (TimeoutError, RuntimeError, ValueError, OSError) as exc:
            print(f"\nairdamper campaign: {str(exc).splitlines()[0]}", file=sys.stderr)
            status = 1
        results = self._results()
        if results:
            self._write_outputs(results)
        left = [s.label for s in self.campaign.sweeps if not self.state.is_finished(s)]
        if left and status == 0:
            print(
                f"airdamper campaign: not finished: {', '.join(left)} (run again to resume)", file=sys.stderr
            )
            status = 1
        return status

    # -- running -------------------------------------------------------------------------------------------
    def _segment(self, number: int, specs: list[SweepSpec]) -> None:
        todo = [s for s in specs if not self.state.is_finished(s)]
        if not todo:
            return
        graph = None
        if self.args.sim:
            from airdamper_rig.experiment.sim_graph import start_sim_graph

            rig = "without the damper" if todo[0].no_damper else "with the damper"
            print(f"rig {number} ({rig}; params: {', '.join(todo[0].params) or 'default'})", file=sys.stderr)
            graph = start_sim_graph(
                self.out / f"graph-{number}", [Path(p) for p in todo[0].params], self.args.real_time_factor,
                self.args.up_timeout, damper_attached=not todo[0].no_damper,
            )  # fmt: skip
        else:
            self._check_rig(todo[0])
        try:
            for spec in todo:
                self._sweep(spec, graph)
        finally:
            if graph is not None:
                graph.stop()

    def _check_rig(self, spec: SweepSpec) -> None:
        """Hardware: the running graph's geometry must be the one the sweep's parameter files give; the
        operator is asked to change the rig (and restart the graph with them) until it is."""
        from airdamper_rig.experiment.operator import ask_operator

        expected = expected_geometry(spec.params)
        while True:
            differing = self._geometry_differences(expected)
            if not differing:
                return
            where = (
                f"airdamper up --params {' --params '.join(spec.params)}" if spec.params else "airdamper up"
            )
            message = (
                f"{spec.label}: the running graph's rig differs ({', '.join(differing)}); set the rig up for "
                f"it and restart the graph with `{where}`"
            )
            if self.args.yes:  # nobody to change the rig
                raise ValueError(message)
            ask_operator(message, assume_yes=False)

    @staticmethod
    def _geometry_differences(expected: Any) -> list[str]:
        from dataclasses import asdict

        from airdamper_rig.model.geometry import RigGeometry
        from airdamper_rig.rosclient import RosClient

        with RosClient("airdamper_campaign") as client:
            running = RigGeometry.from_mapping(client.dump_parameters("/pressure_controller", timeout_s=30.0))
        a, b = asdict(running), asdict(expected)
        return [f"{n} {a[n]:g} (wanted {b[n]:g})" for n in a if not math.isclose(a[n], b[n], rel_tol=1e-9)]

    def _sweep(self, spec: SweepSpec, graph: Any) -> None:
        from airdamper_rig.cli.sweep import parse_settings
        from airdamper_rig.estimation.campaign_plan import sweep_argv
        from airdamper_rig.experiment.sweep import Sweep

        folder = self.out / spec.folder
        if folder.exists():  # an interrupted attempt: kept beside, measured anew
            folder.rename(folder.with_name(f"{folder.name}.partial-{time.strftime('%Y%m%d-%H%M%S')}"))
        folder.mkdir(parents=True)
        extra = [
            "--point-timeout",
            str(self.args.point_timeout),
            "--settle-timeout",
            str(self.args.settle_timeout),
        ]
        extra += ["--sim"] * self.args.sim + ["--no-record"] * self.args.no_record + ["--yes"] * self.args.yes
        argv = sweep_argv(spec, folder, self._target_zeta_a(spec), extra)
        settings = parse_settings(argv, len(spec.lambdas))
        print(f"\n== {spec.label}: {spec.setting()}, {len(spec.lambdas)} points -> {folder}", file=sys.stderr)
        started = time.monotonic()
        runner = Sweep(settings, spec.lambdas, folder, graph=graph)
        status = runner.execute()
        if status == 130:
            raise KeyboardInterrupt
        if status != 0 or not (folder / "curve.csv").is_file():
            self.incomplete.append(spec.label)
            print(f"airdamper campaign: {spec.label} incomplete (exit {status}); it runs again on resume",
                  file=sys.stderr)  # fmt: skip
            return
        ends = [float(r["t_end_s"]) for r in runner.rows]
        self.state.finish(
            spec, self.out, points=len(runner.rows), wall_s=round(time.monotonic() - started, 1),
            plant_time_s=max(ends) - runner.plant_start_s if ends else math.nan,
        )  # fmt: skip

    def _target_zeta_a(self, spec: SweepSpec) -> float | None:
        """The target_zeta_a to command: the spec's, or its pressure in the running rig's nominal terms."""
        if spec.no_damper or spec.zeta_a is not None:
            return spec.zeta_a
        from airdamper_rig.model.damper import zeta_a_at_pressure

        return float(zeta_a_at_pressure(expected_geometry(spec.params), float(spec.pressure_pa or math.nan)))

    # -- outputs -------------------------------------------------------------------------------------------
    def _results(self) -> list[Any]:
        from airdamper_rig.estimation.campaign_results import SweepResult
        from airdamper_rig.estimation.curve import read_curve_csv
        from airdamper_rig.model.geometry import geometry_from_params_file

        results = []
        for spec in self.campaign.sweeps:
            record = self.state.finished.get(spec.label)
            folder = self.out / spec.folder
            if record is None or not (folder / "curve.csv").is_file():
                continue
            params = folder / "params.yaml"
            geometry = (
                geometry_from_params_file(params, "pressure_controller")
                if params.is_file()
                else expected_geometry(spec.params)
            )
            rows = read_curve_csv(folder / "curve.csv")
            results.append(SweepResult(spec, rows, geometry, float(record.get("plant_time_s", math.nan))))
        return results

    def _write_outputs(self, results: list[Any]) -> None:
        from airdamper_rig.estimation.campaign_results import (
            family_text,
            paper_table_data,
            paper_table_text,
            write_campaign_csv,
        )
        from airdamper_rig.report.campaign_figures import plot_family

        write_campaign_csv(results, self.out / "campaign.csv")
        title = (
            f"campaign {self.campaign.name}: each sweep against the physical theory at its operating point"
        )
        plot_family(results, self.out / "campaign.png", title=title)
        summary = {
            "campaign": self.campaign.name,
            "sweeps": {r.spec.label: self.state.finished[r.spec.label] for r in results},
            "plant_time_s": sum(r.plant_time_s for r in results if math.isfinite(r.plant_time_s)),
            "paper_table": paper_table_data(results),
        }
        (self.out / "campaign_summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
        print(family_text(results))
        table = paper_table_text(results)
        if table:
            print(table)
        wall_s = time.monotonic() - self.started
        print(
            f"campaign folder: {self.out} (campaign.csv, campaign.png; this run {wall_s:.0f} s of wall time)"
        )


def expected_geometry(params: tuple[str, ...]) -> Any:
    """The nominal geometry of config/rig.yaml with the sweep's parameter files after it (later files win)."""
    import yaml

    from airdamper_rig.bringup.ament import config_file
    from airdamper_rig.model.geometry import RigGeometry

    values: dict[str, Any] = {}
    for path in [config_file("rig.yaml"), *map(Path, params)]:
        try:
            doc = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise CampaignError(f"cannot read parameter file {path}: {exc}") from None
        values.update(((doc.get("/**") or {}).get("ros__parameters")) or {})
    try:
        return RigGeometry.from_mapping(values)
    except (TypeError, ValueError) as exc:
        raise CampaignError(f"parameter files {', '.join(params)}: {exc}") from None
