"""`airdamper fit` as a process on curve.csv files: the report, --json, --out, and one line (exit 2) for
bad input. No ROS involved."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_identification import FREQUENCIES_HZ, NOMINAL, RIGS, truth

from airdamper_rig.estimation.curve import TransmissibilityPoint, write_curve_csv
from airdamper_rig.estimation.identification import synthetic_curve
from airdamper_rig.model import damper

AIRDAMPER = str(Path(sys.executable).parent / "airdamper")
RIG = RIGS["... and a 2.7 mm capillary"]


def write_curve(
    path: Path, pressure_pa: float, frequencies: np.ndarray = FREQUENCIES_HZ, seed: int = 1
) -> Path:
    """A curve.csv as `airdamper sweep` writes it, measured on RIG at pressure_pa (nominal k, zeta_a)."""
    curve = synthetic_curve(RIG, pressure_pa, frequencies, np.random.default_rng(seed))
    props = damper.damper_properties(NOMINAL, pressure_pa)
    points = [
        TransmissibilityPoint(
            frequency_hz=curve.frequency_hz[i], lambda_=curve.frequency_hz[i] / NOMINAL.natural_frequency_hz,
            mt1=curve.mt1[i], phase_deg=curve.phase_deg[i], mt1_std=curve.mt1_std[i],
            phase_std_deg=curve.phase_std_deg[i], mt1_ci95_low=math.nan, mt1_ci95_high=math.nan,
            thd_base=1e-3, thd_sprung=1e-3, snr_base_db=60.0, snr_sprung_db=60.0, n_base=5000, n_sprung=5000,
            t_start_s=10.0 * i, t_end_s=10.0 * i + 8, k=float(props.k), zeta_a=float(props.zeta_a),
            pressure_pa=pressure_pa, frequency_std_hz=3e-5,
        )
        for i in range(curve.size)
    ]  # fmt: skip
    write_curve_csv(points, path)
    return path


def fit(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([AIRDAMPER, "fit", *args], capture_output=True, text=True, timeout=120)


def test_fit_json_and_out_folder(tmp_path: Path) -> None:
    curve = write_curve(tmp_path / "curve.csv", 2e5)
    proc = fit(str(curve), "--json", "--out", str(tmp_path / "fit"))
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    for name, value in truth(RIG, 2e5).items():
        entry = result[name]
        assert set(entry) >= {"value", "std", "ci95"}
        assert entry["ci95"][0] < entry["value"] < entry["ci95"][1]
        assert entry["value"] == pytest.approx(value, rel=0.03), name
    assert result["k"]["free"] is False and result["zeta_a"]["free"] is True
    assert 0.3 < result["chi2_per_dof"] < 3.0
    assert result["correlation"]["names"] == ["natural_frequency_hz", "system_damping_ratio", "zeta_a"]
    assert result["implied"]["pipe_diameter_m"]["value"] == pytest.approx(2.7e-3, rel=0.01)
    assert len(result["curves"][0]["points"]) == FREQUENCIES_HZ.size
    assert json.loads((tmp_path / "fit" / "fit.json").read_text())["chi2"] == result["chi2"]
    assert (tmp_path / "fit" / "fit.png").stat().st_size > 10_000


def test_a_curve_below_its_resonance_is_fitted_on_its_flank_and_says_so(tmp_path: Path) -> None:
    proc = fit(str(write_curve(tmp_path / "flank.csv", 2e5, FREQUENCIES_HZ[:9])))
    assert proc.returncode == 0, proc.stderr
    assert "no curve crosses its resonance: fitted on the flank" in proc.stdout


def test_fit_report_says_the_rig_is_stiffer_than_nominal(tmp_path: Path) -> None:
    proc = fit(str(write_curve(tmp_path / "a.csv", 2e5)), str(write_curve(tmp_path / "b.csv", 3.5e5, seed=2)))
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert (
        "fit of 2 curve(s), 34 points" in out and "free: natural_frequency_hz, system_damping_ratio, k" in out
    )
    assert "25.0 % above nominal (2.478 Hz): with m1 = 4 kg the spring rate is 151" in out
    assert "operating point of each curve:" in out and "350000 Pa: k = " in out
    assert "residuals (data - model) / std:" in out


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("few", "too few points: 3 usable"),
        ("singular", "singular fit (at the start): the data cannot separate natural_frequency_hz"),
        ("free", "free parameters must be distinct names"),
        ("missing", "cannot read"),
        ("columns", "missing column(s) mt1_std"),
    ],
)
def test_bad_input_gets_one_line_and_exit_2(tmp_path: Path, case: str, message: str) -> None:
    path = tmp_path / "curve.csv"
    args = [str(path)]
    if case == "few":
        write_curve(path, 2e5, FREQUENCIES_HZ[8:11])
    elif case in ("singular", "free"):
        write_curve(path, 2e5)
        args += [
            "--free",
            "natural_frequency_hz,system_damping_ratio,k,zeta_a" if case == "singular" else "f1",
        ]
    elif case == "columns":
        path.write_text("frequency_hz,lambda,mt1,phase_deg\n2.0,0.8,1.5,-10\n")
    proc = fit(*args)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("airdamper fit: ") and message in lines[0], proc.stderr


def test_fit_on_the_uff_file_gives_the_parameters_of_curve_csv(tmp_path: Path) -> None:
    from airdamper_rig.estimation.curve import read_curve_csv
    from airdamper_rig.estimation.frf_files import write_frf_uff

    results = []
    for i, pressure in enumerate((1.5e5, 3.5e5)):  # two pressures: all four parameters free
        curve = write_curve(tmp_path / f"curve{i}.csv", pressure, seed=10 + i)
        write_frf_uff(read_curve_csv(curve), tmp_path / f"frf{i}.uff", ["X1/U"])
    for kind in ("curve{}.csv", "frf{}.uff"):
        proc = fit(*(str(tmp_path / kind.format(i)) for i in range(2)), "--json")
        assert proc.returncode == 0, proc.stderr
        results.append(json.loads(proc.stdout))
    csv_fit, uff_fit = results
    for name in ("natural_frequency_hz", "system_damping_ratio", "k", "zeta_a"):
        for key in ("value", "std"):
            assert uff_fit[name][key] == pytest.approx(csv_fit[name][key], rel=1e-7), (name, key)
    assert uff_fit["chi2"] == pytest.approx(csv_fit["chi2"], rel=1e-6)


def test_fit_on_an_analysers_uff_without_stds_takes_the_uncertainty_from_the_scatter(tmp_path: Path) -> None:
    """An FRF from elsewhere: dataset 58 only (no companions), so equal relative weights; pyuff writes it
    in ASCII, as most analysers do."""
    import pyuff

    datasets = []
    for seed in (4, 5):  # two measurements of the same FRF: one file, two datasets
        curve = synthetic_curve(RIG, 2e5, FREQUENCIES_HZ, np.random.default_rng(seed), mt1_rel_std=2e-3)
        h = curve.mt1 * np.exp(1j * np.radians(curve.phase_deg))
        datasets.append(pyuff.prepare_58(
            func_type=4, rsp_node=2, rsp_dir=3, ref_node=1, ref_dir=3, data=h, x=curve.frequency_hz,
            id1=f"analyser FRF {seed}", rsp_ent_name="mass", ref_ent_name="base", abscissa_spacing=0,
            abscissa_spec_data_type=18, ordinate_spec_data_type=8, orddenom_spec_data_type=8,
        ))  # fmt: skip
    path = tmp_path / "analyser.uff"
    pyuff.UFF(str(path)).write_sets(datasets, mode="add")
    proc = fit(str(path), "--pressure-pa", "2e5", "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["chi2_per_dof"] == pytest.approx(1.0, rel=1e-6)
    for name, value in truth(RIG, 2e5).items():
        if result[name]["free"]:
            assert abs(result[name]["value"] - value) < 4 * result[name]["std"], name
    missing = fit(str(path), "--json")  # no pressure anywhere: one line that says so
    assert missing.returncode == 2 and "give the pressure" in missing.stderr
