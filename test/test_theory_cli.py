"""`airdamper theory ...` as a real subprocess: every subcommand's JSON parses and has the stable keys."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
AIRDAMPER = Path(sys.prefix) / "bin" / "airdamper"
if not AIRDAMPER.exists():
    AIRDAMPER = REPO / ".venv" / "bin" / "airdamper"


def theory(*argv: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "MPLBACKEND": "Agg", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    proc = subprocess.run(
        [str(AIRDAMPER), "theory", *argv], capture_output=True, text=True, timeout=180, env=env, cwd=REPO
    )
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def theory_json(*argv: str) -> object:
    return json.loads(theory(*argv, "--json").stdout)


def test_table3_json() -> None:
    rows = theory_json("table3")
    assert isinstance(rows, list) and len(rows) == 12
    for row in rows:
        assert set(row) == {"k", "mt1_min", "zeta_a_opt", "paper_mt1_min", "paper_zeta_a_opt"}
        assert round(row["mt1_min"], 3) == pytest.approx(row["paper_mt1_min"])
    assert rows[-1]["k"] == 0.9 and rows[-1]["zeta_a_opt"] == pytest.approx(0.614, abs=5e-4)


def test_table3_human() -> None:
    out = theory("table3").stdout
    assert "Table 3" in out and "2.538" in out


def test_hinf_json() -> None:
    rows = theory_json("hinf", "--k", "0.2,0.9")
    assert [r["k"] for r in rows] == [0.2, 0.9]
    keys = {"k", "zeta_a_opt", "peak_mt1", "lambda_peak", "lambda1_zeta_a_opt", "lambda1_peak_mt1"}
    for r in rows:
        assert keys <= set(r)
        assert r["peak_mt1"] <= r["lambda1_peak_mt1"]
    assert rows[1]["lambda1_lambda_peak"] == pytest.approx(1.29, abs=0.01)
    physical = theory_json("hinf", "--k", "0.4", "--model", "physical", "--tank-volume-ratio", "60")
    assert physical[0]["peak_mt1"] < rows[0]["peak_mt1"]


def test_curve_from_k_zeta_writes_csv_and_png(tmp_path: Path) -> None:
    out = tmp_path / "c"
    result = theory_json(
        "curve", "--k", "0.4", "--zeta-a", "0.33", "--points", "101", "--log-y", "--out", str(out)
    )
    assert {"k", "zeta_a", "csv", "png", "peaks"} <= set(result)
    assert set(result["peaks"]) == {"case1", "paper", "physical"}
    assert result["peaks"]["case1"]["peak_mt1"] == pytest.approx(3.921, abs=1e-3)
    with open(result["csv"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 101
    assert {"lambda", "frequency_hz", "mt1_case1", "mt1_paper", "mt1_physical", "phase_paper_deg"} <= set(
        rows[0]
    )
    assert Path(result["png"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_curve_from_geometry_and_pressure(tmp_path: Path) -> None:
    params = REPO / "config" / "rig.yaml"
    result = theory_json("curve", "--pressure-pa", "2e5", "--params", str(params), "--out", str(tmp_path))
    assert result["pressure_pa"] == 2e5
    assert result["k"] == pytest.approx(0.4, abs=0.005) and result["zeta_a"] == pytest.approx(0.33, abs=0.005)
    longer = theory_json("curve", "--pressure-pa", "2e5", "--pipe-length-m", "6", "--out", str(tmp_path))
    assert longer["zeta_a"] == pytest.approx(2 * result["zeta_a"], rel=1e-9)


def test_figures(tmp_path: Path) -> None:
    drawn = theory_json("figures", "--out", str(tmp_path))
    names = {d["figure"][:5] for d in drawn}
    expected = {"fig02", "fig03", "fig04", "fig06", "fig07", "fig08", "fig09", "fig10", "fig11", "fig12"}
    assert names == expected | {"fig14", "fig15", "fig16"}
    for d in drawn:
        assert Path(d["path"]).stat().st_size > 10_000 and d["title"]


def test_design_json() -> None:
    result = theory_json("design", "--k", "0.4", "--zeta-a", "0.33", "--pressure-pa", "3e5")
    keys = {"pi_over_nt_pa", "pressure_pa", "tank_volume_ratio", "pipe_diameter_for_length_m"}
    assert keys | {"pipe_length_for_diameter_m", "best_pressure_for_geometry"} <= set(result)
    assert result["pipe_diameter_for_length_m"] == pytest.approx(2.85e-3, rel=2e-3)
    assert result["pressure_pa"] == 3e5
    assert set(result["best_pressure_for_geometry"]) == {
        "paper_lambda1",
        "paper_hinf",
        "physical_lambda1",
        "physical_hinf",
    }


def test_discrepancies_json() -> None:
    items = theory_json("discrepancies")
    assert len(items) >= 12
    for d in items:
        assert {"id", "where", "paper", "correct", "why", "values"} <= set(d)
    assert "eq10_q2" in {d["id"] for d in items}
    assert "unreachable_pipes" in theory("discrepancies").stdout


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["hinf", "--k", "-0.5"], "k must be > 0"),
        (["hinf", "--k", "abc"], "comma-separated"),
        (["curve", "--k", "0.4"], "--zeta-a"),
        (["curve", "--k", "0.4", "--zeta-a", "nan"], "zeta_a"),
        (["design", "--k", "0.4", "--zeta-a", "0.3", "--pipe-diameter-m", "-1"], "pipe_diameter_m"),
        (["design", "--k", "0.4", "--zeta-a", "0.3", "--params", "/nonexistent/rig.yaml"], "rig.yaml"),
        (["table3", "--zeta1", "-1"], "zeta1"),
    ],
)
def test_bad_input_is_a_clear_error_without_traceback(argv: list[str], needle: str) -> None:
    proc = theory(*argv, check=False)
    assert proc.returncode == 2
    assert needle in proc.stderr and "Traceback" not in proc.stderr
