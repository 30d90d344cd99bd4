"""Issue 31 item 2, pure parts: campaign files (parsing, one-line errors, rigs and graphs), resuming, the
paper's Tables 4-6 beside theory and measurement, campaign.csv. No ROS."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from airdamper_rig.estimation.campaign_plan import (
    CampaignError,
    CampaignState,
    load_campaign,
    parse_campaign,
    sweep_argv,
)
from airdamper_rig.estimation.campaign_results import (
    CAMPAIGN_COLUMNS,
    SweepResult,
    family_text,
    paper_rows,
    paper_table_text,
    write_campaign_csv,
)
from airdamper_rig.estimation.sweep_plan import DEFAULT_LAMBDAS
from airdamper_rig.model.geometry import RigGeometry, geometry_from_params_file

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "config" / "campaigns" / "paper.yaml"


def test_the_paper_campaign_is_three_sweeps_on_three_rigs() -> None:
    campaign = load_campaign(PAPER)
    labels = [s.label for s in campaign.sweeps]
    assert labels == ["case (i): no damper", "case (ii): k 0.2, zeta_a 0.2", "case (iii): k 0.4, zeta_a 0.33"]
    assert [s.paper_table for s in campaign.sweeps] == [4, 5, 6]
    assert all(s.lambdas == DEFAULT_LAMBDAS for s in campaign.sweeps)
    assert [len(seg) for seg in campaign.segments()] == [1, 1, 1]  # each case is another rig
    assert campaign.sweeps[0].no_damper and campaign.sweeps[2].zeta_a == 0.33
    assert campaign.sweeps[1].params[0].endswith("paper_case2.yaml")
    assert all(s.max_error == 2e-3 and s.target_rel_std is None for s in campaign.sweeps)  # within 0.2 %


def test_case_ii_geometry_gives_k_0_2_at_zeta_a_0_2_within_reach() -> None:
    """The design equations, written out here (docs/physics.md): k_a = 2 n p s^2 / v_t, c_a = 2 s^2 / c_r."""
    base = geometry_from_params_file(REPO / "config" / "rig.yaml")
    case2 = yaml.safe_load((REPO / "config" / "campaigns" / "paper_case2.yaml").read_text())["/**"]
    g = base.replace(**case2["ros__parameters"])
    s = math.pi / 4 * (g.piston_diameter_m**2 - g.rod_diameter_m**2)
    v_c = s * g.cylinder_height_m
    c_r = math.pi * g.pipe_diameter_m**4 / (128 * g.air_viscosity_pa_s * g.pipe_length_m)
    c_a = 2 * s**2 / c_r
    zeta_a_sqrt_k = c_a / (2 * math.sqrt(g.spring_rate_n_per_m * g.sprung_mass_kg))
    k = (zeta_a_sqrt_k / 0.2) ** 2  # at zeta_a = 0.2
    pressure = k * g.spring_rate_n_per_m * g.tank_volume_ratio * v_c / (2 * g.polytropic_index * s**2)
    assert k == pytest.approx(0.2, abs=5e-4)
    assert 1.2e5 < pressure < 6.0e5  # above the atmosphere the valve vents to, below pressure_max_pa


def write(tmp_path: Path, doc: object) -> Path:
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize(
    ("doc", "why"),
    [
        ({"sweeps": []}, "'sweeps' must be a non-empty list"),
        ({"sweeps": [{"zeta_a": 0.3}]}, "'label'"),
        ({"sweeps": [{"label": "a"}]}, "exactly one of"),
        ({"sweeps": [{"label": "a", "zeta_a": 0.3, "no_damper": True}]}, "exactly one of"),
        ({"sweeps": [{"label": "a", "zeta_a": -1}]}, "zeta_a must be a number"),
        ({"sweeps": [{"label": "a", "zeta_a": 0.3, "lambda": "x"}]}, "lambda"),
        ({"sweeps": [{"label": "a", "zeta_a": 0.3, "params": "missing.yaml"}]}, "params file not found"),
        ({"sweeps": [{"label": "a", "zeta_a": 0.3, "zeta": 1}]}, "unknown key"),
        ({"sweeps": [{"label": "a", "zeta_a": 0.3}, {"label": "a", "zeta_a": 0.2}]}, "unique"),
        ({"sweeps": [{"label": "a", "zeta_a": 0.3, "paper_table": 7}]}, "paper_table"),
        ({"sweeps": [{"label": "a", "zeta_a": 0.3, "target_rel_std": 1e-3, "max_error": 1e-3}]}, "not both"),
        ([1, 2], "expected a mapping"),
    ],
)
def test_bad_campaign_files_are_one_line_errors_naming_file_and_key(
    tmp_path: Path, doc: object, why: str
) -> None:
    path = write(tmp_path, doc)
    with pytest.raises(CampaignError, match=why) as info:
        load_campaign(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_unreadable_and_non_yaml_files(tmp_path: Path) -> None:
    with pytest.raises(CampaignError, match="cannot read"):
        load_campaign(tmp_path / "none.yaml")
    (tmp_path / "bad.yaml").write_text("sweeps: [\n")
    with pytest.raises(CampaignError, match="not YAML"):
        load_campaign(tmp_path / "bad.yaml")


def test_a_pressure_family_shares_one_graph_and_defaults_apply(tmp_path: Path) -> None:
    (tmp_path / "tank.yaml").write_text("/**:\n  ros__parameters:\n    tank_volume_ratio: 90.0\n")
    doc = {
        "lambda": "0.8:1.2:0.1",
        "target_rel_std": 1e-3,
        "sweeps": [
            {"label": "1.5 bar", "pressure_pa": 1.5e5},
            {"label": "2.5 bar", "pressure_pa": 2.5e5, "lambda": [0.9, 1.1]},
            {"label": "bare", "no_damper": True},
            {"label": "big tank", "zeta_a": 0.3, "params": "tank.yaml"},
            {"label": "big tank 2", "zeta_a": 0.25, "params": ["tank.yaml"], "max_error": 2e-3},
        ],
    }
    campaign = parse_campaign(doc, tmp_path / "family.yaml")
    assert [[s.label for s in seg] for seg in campaign.segments()] == [
        ["1.5 bar", "2.5 bar"], ["bare"], ["big tank", "big tank 2"],
    ]  # fmt: skip
    first, second = campaign.sweeps[:2]
    assert first.lambdas == (0.8, 0.9, 1.0, 1.1, 1.2) and second.lambdas == (0.9, 1.1)
    assert first.target_rel_std == 1e-3 and first.folder == "01-1-5-bar"
    argv = sweep_argv(first, tmp_path / "x", 0.41, ["--sim"])
    assert argv[argv.index("--zeta-a") + 1] == "0.41" and "--target-rel-std" in argv and argv[-1] == "--sim"
    assert "--no-damper" in sweep_argv(campaign.sweeps[2], tmp_path, None)
    last = campaign.sweeps[-1]  # a sweep's own precision replaces the file's default, not adds to it
    assert (last.max_error, last.target_rel_std) == (2e-3, None)


def test_resume_keeps_finished_sweeps_and_refuses_a_changed_plan(tmp_path: Path) -> None:
    campaign = load_campaign(PAPER)
    state = CampaignState.open(tmp_path, campaign)
    state.finish(campaign.sweeps[0], tmp_path, plant_time_s=61.5, points=17)
    again = CampaignState.open(tmp_path, campaign)
    assert [again.is_finished(s) for s in campaign.sweeps] == [True, False, False]
    assert again.finished["case (i): no damper"]["plant_time_s"] == 61.5
    doc = yaml.safe_load(PAPER.read_text())
    doc["sweeps"][0]["lambda"] = [0.9, 1.0]
    changed = parse_campaign(doc, PAPER)
    with pytest.raises(CampaignError, match="another plan"):
        CampaignState.open(tmp_path, changed)
    (tmp_path / "campaign.json").write_text("{")
    with pytest.raises(CampaignError, match="not a campaign state file"):
        CampaignState.open(tmp_path, campaign)


# ---- the paper's tables, from synthetic measured sweeps ----------------------------------------------------
def case1_mt1(lam: np.ndarray, zeta1: float = 0.133) -> np.ndarray:
    """Eq 14 written out: |(1 + 2 j zeta1 lam) / (1 - lam^2 + 2 j zeta1 lam)|."""
    return np.abs((1 + 2j * zeta1 * lam) / (1 - lam**2 + 2j * zeta1 * lam))


def measured(lam: np.ndarray, mt1: np.ndarray, k: float, zeta_a: float, seed: int) -> list[dict[str, float]]:
    rng = np.random.default_rng(seed)
    std = 5e-4 * mt1
    return [
        {"frequency_hz": 2.478 * x, "lambda": float(x), "mt1": float(m + s * rng.standard_normal()),
         "phase_deg": -10.0, "mt1_std": float(s), "k": k, "zeta_a": zeta_a, "pressure_pa": 2e5,
         "t_start_s": 3.0 * i, "t_end_s": 3.0 * i + 2}
        for i, (x, m, s) in enumerate(zip(lam, mt1, std, strict=True))
    ]  # fmt: skip


def test_paper_table_holds_printed_model_physical_and_measured_values_and_names_the_errors() -> None:
    campaign = load_campaign(PAPER)
    lam = np.array(DEFAULT_LAMBDAS)
    case1 = SweepResult(campaign.sweeps[0], measured(lam, case1_mt1(lam), 0.0, 0.0, 1), RigGeometry(), 60.0)
    rows = paper_rows(case1)
    peak, peak_lam = rows[0], rows[1]
    assert (peak.paper_theory, peak.paper_experiment) == (3.798, 3.70)
    assert peak.paper_model == pytest.approx(3.921, abs=1e-3)  # the paper's eq 14, evaluated correctly
    assert peak.physical_theory == pytest.approx(3.921, abs=1e-3)  # case 1: the same physics
    assert peak.measured == pytest.approx(3.921, abs=5 * peak.measured_std + 0.002)
    assert peak_lam.paper_experiment == 1.25 and peak_lam.physical_theory == pytest.approx(0.983, abs=1e-3)
    text = paper_table_text([case1])
    assert "3.798" in text and "3.921" in text and "where the paper is wrong" in text
    assert "Table 4" in text and "natural frequency was probably about 25 %" in text


def test_campaign_csv_and_family_text(tmp_path: Path) -> None:
    campaign = load_campaign(PAPER)
    lam = np.array(DEFAULT_LAMBDAS)
    result = SweepResult(campaign.sweeps[0], measured(lam, case1_mt1(lam), 0.0, 0.0, 2), RigGeometry(), 55.0)
    write_campaign_csv([result, result], tmp_path / "campaign.csv")
    with (tmp_path / "campaign.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert list(table[0]) == list(CAMPAIGN_COLUMNS) and len(table) == 34
    assert table[0]["label"] == "case (i): no damper" and float(table[0]["damper_attached"]) == 0
    errors = np.array([float(r["error_rel"]) for r in table])
    assert np.max(np.abs(errors)) < 3e-3 and abs(float(table[7]["theory_mt1"]) - case1_mt1(lam)[7]) < 1e-6
    assert "110.0" in family_text([result, result])  # the plant time, summed
    json.dumps(paper_rows(result)[0].__dict__)  # plain data
