"""Issue 31 item 3 (pure): `compare` flags a 1 % change of the true spring rate as significant and two runs of
one rig with different seeds as not, in >= 95 % of seed pairs; interpolation where the lambdas differ.

The curves are synthetic runs made here, not by the code under test: the base-excited mass on k1 || c1 and the
three-element air damper written out in SI, measured at lambdas that each run realises a little differently
(the cam's frequency), with point stds drawn over the estimator's range and reported with their own scatter
(an estimated std), and an operating point read with the pressure transducer's error.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from airdamper_rig.estimation.compare import Curve, compare, compare_all, peak_of, sidak_threshold
from airdamper_rig.estimation.sweep_plan import DEFAULT_LAMBDAS

M1, K1, ZETA1, NT = 4.0, 970.0, 0.133, 60.0
K_RATIO, ZETA_A = 0.3985, 0.3292  # the default rig at 2 bar


def true_mt1(omega: np.ndarray, k1: float) -> np.ndarray:
    """|X1/U| of the rig with suspension spring ``k1`` [N/m] (the damper's air is unchanged)."""
    k_a = K_RATIO * K1
    c_a = 2.0 * ZETA_A * math.sqrt(k_a * M1)
    c1 = 2.0 * ZETA1 * math.sqrt(K1 * M1)  # the dashpot is the same whatever the spring
    s = 1j * omega
    tank = k_a + c_a * s
    damper = NT * k_a * tank / (NT * k_a + tank)
    support = k1 + c1 * s + damper
    return np.asarray(np.abs(support / (support + M1 * s * s)))


def run(rng: np.random.Generator, k1: float, lambdas: tuple[float, ...] = DEFAULT_LAMBDAS) -> list[dict]:
    """One sweep's curve.csv rows: lambda = measured frequency / nominal f1."""
    w1 = math.sqrt(K1 / M1)
    lam = np.array(lambdas) * (1.0 + rng.normal(0.0, 3e-4, len(lambdas)))
    rel_std = rng.uniform(3e-4, 1.5e-3, lam.size)
    truth = true_mt1(lam * w1, k1)
    measured = truth * (1.0 + rel_std * rng.standard_normal(lam.size))
    reported = rel_std * np.sqrt(rng.chisquare(60, lam.size) / 60)  # a std estimated from ~60 residuals
    k = K_RATIO * (1.0 + rng.normal(0.0, 2e-3))
    return [
        {"lambda": float(x), "mt1": float(m), "mt1_std": float(m * s), "k": k, "zeta_a": ZETA_A}
        for x, m, s in zip(lam, measured, reported, strict=True)
    ]


def verdict(a: list[dict], b: list[dict]) -> bool:
    return bool(compare(Curve.from_rows("a", a), Curve.from_rows("b", b)).significant)


def test_same_rig_different_seeds_is_not_significant_and_a_1_percent_stiffer_spring_is() -> None:
    pairs = 60
    false_alarms = sum(
        verdict(run(np.random.default_rng(2 * i), K1), run(np.random.default_rng(2 * i + 1), K1))
        for i in range(pairs)
    )
    detected = sum(
        verdict(run(np.random.default_rng(1000 + i), K1), run(np.random.default_rng(2000 + i), 1.01 * K1))
        for i in range(pairs)
    )
    assert false_alarms <= 0.05 * pairs, false_alarms
    assert detected >= 0.95 * pairs, detected


def test_the_stiffer_spring_is_stated_in_sentences_with_z_scores() -> None:
    a, b = run(np.random.default_rng(5), K1), run(np.random.default_rng(6), 1.01 * K1)
    (result,) = compare_all([Curve.from_rows("before", a), Curve.from_rows("after", b)])
    text = " | ".join(result.sentences())
    assert text.startswith("peak ") and "z = " in text and "Mt1 differs at" in text, text
    lam_diff = next(d for d in result.peaks if d.quantity == "peak_lambda")
    true_shift = 1.11338 - 1.10897  # true_mt1's peaks (0.40 %: the damper's air spring does not change)
    assert abs(lam_diff.difference - true_shift) < 3 * lam_diff.std


def test_interpolation_between_different_lambdas_is_unbiased_and_its_std_honest() -> None:
    """The other curve measured on a grid offset by half a step: z of the differences ~ N(0, 1)."""
    offset = tuple(0.5 * (a + b) for a, b in itertools.pairwise(DEFAULT_LAMBDAS))
    zs = []
    for i in range(40):
        a = run(np.random.default_rng(300 + i), K1)
        b = run(np.random.default_rng(400 + i), K1, offset)
        zs += [d.z for d in compare(Curve.from_rows("a", a), Curve.from_rows("b", b)).points]
    zs = np.array(zs)
    assert abs(np.mean(zs)) < 0.15 and 0.8 < np.std(zs) < 1.2, (np.mean(zs), np.std(zs))


def test_peak_is_unbiased_and_its_std_matches_its_scatter_over_runs() -> None:
    peaks = [peak_of(Curve.from_rows("r", run(np.random.default_rng(700 + i), K1))) for i in range(40)]
    values, lams = np.array([p.mt1 for p in peaks]), np.array([p.lam for p in peaks])
    assert abs(np.mean(values) - 2.08415) < 3 * np.std(values) / math.sqrt(40)  # true_mt1's peak
    assert abs(np.mean(lams) - 1.10897) < 3 * np.std(lams) / math.sqrt(40)
    assert np.std(values) == pytest.approx(np.mean([p.mt1_std for p in peaks]), rel=0.3)
    assert np.std(lams) == pytest.approx(np.mean([p.lam_std for p in peaks]), rel=0.4)
    assert all(p.resolved for p in peaks)


def test_lambdas_outside_the_other_range_are_skipped_and_a_peak_at_the_edge_is_not_compared() -> None:
    a = run(np.random.default_rng(1), K1)
    short = run(np.random.default_rng(2), K1, DEFAULT_LAMBDAS[:6])  # 0.5 .. 0.9: rising, no peak inside
    result = compare(Curve.from_rows("a", a), Curve.from_rows("b", short))
    assert len(result.points) == 5 or len(result.points) == 6
    assert len(result.skipped_lambdas) == 17 - len(result.points)
    assert not result.other_peak.resolved and result.peaks == []


def test_sidak_threshold_and_bad_input() -> None:
    assert sidak_threshold(19) == pytest.approx(3.46, abs=0.01)
    assert sidak_threshold(1) == pytest.approx(2.576, abs=0.001)
    with pytest.raises(ValueError, match="fewer than two usable points"):
        Curve.from_rows("x", [{"lambda": 1.0, "mt1": 2.0, "mt1_std": 1e-3}, {"lambda": math.nan}])
    with pytest.raises(ValueError, match="at least two curves"):
        compare_all([Curve.from_rows("a", run(np.random.default_rng(0), K1))])


def write_run(folder: Path, rows: list[dict]) -> Path:
    """A run folder as `airdamper sweep` leaves it (curve.csv only: the geometry is then the default)."""
    from airdamper_rig.estimation.curve import TransmissibilityPoint, write_curve_csv

    defaults = dict.fromkeys(("phase_deg", "phase_std_deg", "thd_base", "thd_sprung"), 0.0)
    defaults |= dict.fromkeys(("mt1_ci95_low", "mt1_ci95_high", "snr_base_db", "snr_sprung_db"), math.nan)
    defaults |= {"n_base": 500.0, "n_sprung": 500.0, "t_start_s": 0.0, "t_end_s": 1.0, "pressure_pa": 2e5}
    points = [
        TransmissibilityPoint.from_row({**defaults, **r, "frequency_hz": r["lambda"] * 2.478}) for r in rows
    ]
    write_curve_csv(points, folder / "curve.csv")
    return folder


def test_compare_command_reports_sentences_json_and_a_figure(tmp_path: Path) -> None:
    airdamper = str(Path(sys.executable).parent / "airdamper")
    a = write_run(tmp_path / "before", run(np.random.default_rng(11), K1))
    b = write_run(tmp_path / "after", run(np.random.default_rng(12), 1.01 * K1))
    proc = subprocess.run(
        [airdamper, "compare", str(a), str(b / "curve.csv"), "--out", str(tmp_path / "c.png"), "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    (comparison,) = json.loads(proc.stdout)["comparisons"]
    assert (comparison["reference"], comparison["other"]) == ("before", "after")
    assert comparison["significant_count"] > 0 and "z = " in comparison["sentences"][0]
    assert (tmp_path / "c.png").is_file()
    bad = subprocess.run(
        [airdamper, "compare", str(a), str(tmp_path / "none")], capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2 and "no such file" in bad.stderr and "Traceback" not in bad.stderr


def test_rows_without_k_and_zeta_a_take_the_operating_point_from_the_pressure() -> None:
    """As bags replayed offline give them: the template still has the resonance, the peak its scatter."""
    bare = []
    for seed in (21, 22):
        rows = run(np.random.default_rng(seed), K1)
        bare.append(
            [{k: v for k, v in r.items() if k not in ("k", "zeta_a")} | {"pressure_pa": 2e5} for r in rows]
        )
    a, b = (Curve.from_rows(n, rows) for n, rows in zip("ab", bare, strict=True))
    assert a.k == pytest.approx(K_RATIO, rel=0.01)
    result = compare(a, b)
    assert result.reference_peak.lam_std > 1e-4 and not result.significant
