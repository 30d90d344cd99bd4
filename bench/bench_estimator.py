"""Estimator benchmark: this sine-fit estimator vs sdynpy's harmonic_mag_phase vs scipy Welch H1.

All three see identical synthetic records with known truth (white noise, 12-bit quantisation, harmonics,
two board clocks with different rates and sample instants, optionally a slow drift). Per method: variance
of Mt1 and phase over the Cramer-Rao bound, bias, 95% interval coverage and time per point. sdynpy 0.23.0
(bench/requirements-nodeps.txt, installed with --no-deps by `make bench`) is loaded module-by-module so its
GUI dependencies (PyQt5, vtk) are never imported. Trials: AIRDAMPER_BENCH_TRIALS (default 1000).
"""

from __future__ import annotations

import importlib.util
import math
import os
import sys
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from airdamper_rig.estimation.pipeline import EstimatorConfig, TransmissibilityPipeline
from airdamper_rig.estimation.sinefit import Z95, fit_sine, refine_frequency, transfer
from airdamper_rig.estimation.synthetic import Record, StreamSpec, sdof_step_record, steady_record

FREQUENCY_HZ = 2.0
DURATION_S = 10.3  # not a whole number of cycles, nor of Welch segments
RATIO, PHASE_RAD = 1.8, -0.7
HARMONICS = {2: 0.02, 3: 0.01}
SCENARIOS: dict[str, tuple[StreamSpec, StreamSpec]] = {
    "noise + quantisation + harmonics + two clocks": (
        StreamSpec(rate_hz=500.0, harmonics=HARMONICS),
        StreamSpec(rate_hz=480.0, clock_offset_s=1.3e-3, clock_drift_ppm=60.0, harmonics={3: 0.015}),
    ),
    "same + drift (20 um/s)": (
        StreamSpec(rate_hz=500.0, harmonics=HARMONICS, drift_m_per_s=2e-5),
        StreamSpec(
            rate_hz=480.0,
            clock_offset_s=1.3e-3,
            clock_drift_ppm=60.0,
            harmonics={3: 0.015},
            drift_m_per_s=-2e-5,
        ),
    ),
}

Estimate = tuple[float, float, float, float]  # ratio, phase [rad], ratio_std, phase_std (NaN: none)


def load_sdynpy_harmonic() -> types.ModuleType | None:
    """sdynpy.signal_processing.sdynpy_harmonic without importing the sdynpy package (and its GUI deps)."""
    spec = importlib.util.find_spec("sdynpy")
    if spec is None or not spec.submodule_search_locations:
        return None
    folder = Path(next(iter(spec.submodule_search_locations))) / "signal_processing"
    package = types.ModuleType("_sdynpy_signal_processing")
    package.__path__ = [str(folder)]
    sys.modules[package.__name__] = package
    os.environ.setdefault("MPLBACKEND", "Agg")
    mod_spec = importlib.util.spec_from_file_location(
        f"{package.__name__}.sdynpy_harmonic", folder / "sdynpy_harmonic.py"
    )
    module = importlib.util.module_from_spec(mod_spec)
    mod_spec.loader.exec_module(module)
    return module


def cam_refined_frequency_hz(rec: Record) -> float:
    """What the pipeline does first: the 'cam' frequency (truth + 2e-4 error) refined on u."""
    return refine_frequency(rec.tu, rec.u, rec.frequency_hz * (1.0 + 2e-4))[0]


def ours(rec: Record, f: float) -> Estimate:
    """The sine fit on each stream's own timestamps, with drift and harmonics 2..5 columns."""
    t_ref = 0.5 * (rec.tu[0] + rec.tu[-1])
    tr = transfer(fit_sine(rec.tu, rec.u, f, t_ref), fit_sine(rec.tx, rec.x, f, t_ref))
    return tr.ratio, tr.phase_rad, tr.ratio_std, tr.phase_std_rad


def sdynpy_method(harmonic: types.ModuleType) -> Callable[[Record, float], Estimate]:
    """sdynpy harmonic_mag_phase (sin/cos/offset, harmonics 1..5, no drift) at the same refined frequency."""

    def run(rec: Record, f: float) -> Estimate:
        t_ref = 0.5 * (rec.tu[0] + rec.tu[-1])
        mu, pu = harmonic.harmonic_mag_phase(rec.tu - t_ref, rec.u, f, nharmonics=5)
        mx, px = harmonic.harmonic_mag_phase(rec.tx - t_ref, rec.x, f, nharmonics=5)
        phase = float(np.angle(np.exp(1j * (px[0] - pu[0]))))
        return float(mx[0] / mu[0]), phase, math.nan, math.nan

    return run


def welch_h1(rec: Record, _f: float) -> Estimate:
    """H1 = P_ux / P_uu at the bin nearest the excitation; x interpolated onto u's sample times (one grid
    is needed); 95% interval from the coherence, std |H| / |H| = sqrt((1 - g2) / (2 n_d g2))."""
    from scipy import signal

    fs = (rec.tu.size - 1) / (rec.tu[-1] - rec.tu[0])
    x_on_u = np.interp(rec.tu, rec.tx, rec.x)
    nperseg = 1024
    f, p_uu = signal.welch(rec.u, fs, nperseg=nperseg)
    _, p_ux = signal.csd(rec.u, x_on_u, fs, nperseg=nperseg)
    _, coh = signal.coherence(rec.u, x_on_u, fs, nperseg=nperseg)
    i = int(np.argmin(np.abs(f - rec.frequency_hz)))
    h = p_ux[i] / p_uu[i]
    n_d = max(1, (rec.tu.size - nperseg) // (nperseg // 2) + 1)
    g2 = float(min(coh[i], 1.0 - 1e-15))
    rel = math.sqrt((1.0 - g2) / (2.0 * n_d * g2))
    return float(abs(h)), float(np.angle(h)), float(abs(h)) * rel, rel


def evaluate(
    method: Callable[[Record, float], Estimate], records: list[Record], freqs: list[float]
) -> dict[str, float]:
    est = []
    start = time.process_time()
    for rec, f in zip(records, freqs, strict=True):
        est.append(method(rec, f))
    elapsed = (time.process_time() - start) / len(records)
    arr = np.array(est)
    ratio, phase, r_std, p_std = arr.T
    crb = float(np.mean([r.crb_rel_var() for r in records]))
    n = len(records)
    has_std = bool(np.all(np.isfinite(r_std)))
    covered = np.abs(ratio - RATIO) <= Z95 * r_std
    covered_phase = np.abs(np.angle(np.exp(1j * (phase - PHASE_RAD)))) <= Z95 * p_std
    return {
        "var_over_crb": float(np.var(ratio) / RATIO**2 / crb),
        "phase_var_over_crb": float(np.var(phase) / crb),
        "bias": float(np.mean(ratio) / RATIO - 1.0),
        "bias_se": float(np.std(ratio) / RATIO / math.sqrt(n)),
        "phase_bias_rad": float(np.mean(phase) - PHASE_RAD),
        "coverage_95": float(np.mean(covered)) if has_std else math.nan,
        "phase_coverage_95": float(np.mean(covered_phase)) if has_std else math.nan,
        "time_per_point_ms": 1e3 * elapsed,
        "trials": n,
    }


def pipeline_throughput() -> dict[str, float]:
    """The whole streaming pipeline on a stepped SDOF record (3 points): compute time per point."""
    rec, _ = sdof_step_record(np.random.default_rng(3), frequencies_hz=[1.5, 2.6, 3.5], dwell_s=[25, 30, 20])
    pipe = TransmissibilityPipeline(EstimatorConfig(natural_frequency_hz=2.478))
    start = time.process_time()
    points = []
    for i in range(0, rec.tu.size, 50):  # 0.1 s chunks, as the node polls
        pipe.add_base(rec.tu[i : i + 50], rec.u[i : i + 50])
        pipe.add_sprung(rec.tx[i : i + 50], rec.x[i : i + 50])
        points += pipe.poll()
    points += pipe.finish()
    elapsed = time.process_time() - start
    data_s = float(rec.tu[-1] - rec.tu[0])
    return {"points": len(points), "data_s": data_s, "cpu_s": elapsed, "cpu_per_data_s": elapsed / data_s}


def _fmt(v: float, spec: str) -> str:
    return "n/a" if not math.isfinite(v) else format(v, spec)


def run() -> dict[str, Any]:
    trials = int(os.environ.get("AIRDAMPER_BENCH_TRIALS", "1000"))
    harmonic = load_sdynpy_harmonic()
    methods: dict[str, Callable[[Record, float], Estimate]] = {"sine fit (this estimator)": ours}
    if harmonic is not None:
        methods["sdynpy 0.23.0 harmonic_mag_phase"] = sdynpy_method(harmonic)
    methods["scipy Welch H1 (csd/welch)"] = welch_h1
    results: dict[str, Any] = {"trials": trials, "scenarios": {}}
    lines = [
        f"Synthetic records: {FREQUENCY_HZ} Hz, {DURATION_S} s, A_u 1.5 mm, Mt1 {RATIO}, "
        f"phase {PHASE_RAD} rad, "
        "7 um rms noise + 12-bit quantisation (12.2 um), harmonics, base 500 Hz / sprung 480 Hz with 1.3 ms "
        f"offset and 60 ppm clock drift; {trials} trials per scenario. Goals: var/CRB <= 1.05, "
        "|bias| < 1e-4 with drift, coverage 94-96%.",
        "",
        "| scenario | method | var(Mt1)/CRB | var(phase)/CRB | bias Mt1 (+/- se) "
        "| 95% coverage Mt1 / phase [%] | ms/point |",
        "|---|---|---|---|---|---|---|",
    ]
    if harmonic is None:
        lines.insert(1, "\nsdynpy is not installed: `make bench` installs bench/requirements-nodeps.txt.")
    for scenario, (base, sprung) in SCENARIOS.items():
        rng = np.random.default_rng(2024)
        records = [
            steady_record(rng, frequency_hz=FREQUENCY_HZ, duration_s=DURATION_S, ratio=RATIO,
                          phase_rad=PHASE_RAD, base=base, sprung=sprung)
            for _ in range(trials)
        ]  # fmt: skip
        start = time.process_time()
        freqs = [cam_refined_frequency_hz(r) for r in records]
        refine_ms = 1e3 * (time.process_time() - start) / trials
        results["scenarios"][scenario] = {"frequency_refinement_ms": refine_ms}
        for name, method in methods.items():
            r = evaluate(method, records, freqs)
            results["scenarios"][scenario][name] = r
            lines.append(
                f"| {scenario} | {name} | {r['var_over_crb']:.3f} | {r['phase_var_over_crb']:.3f} | "
                f"{r['bias']:+.1e} (+/- {r['bias_se']:.0e}) | {_fmt(100 * r['coverage_95'], '.1f')} / "
                f"{_fmt(100 * r['phase_coverage_95'], '.1f')} | "
                f"{r['time_per_point_ms']:.2f} |"
            )
    refine = [v["frequency_refinement_ms"] for v in results["scenarios"].values()]
    lines.append(
        f"\nms/point: the fit alone at a given frequency (Welch: the spectra). Frequency refinement on u "
        "(Gauss-Newton, done once per point by the pipeline) takes "
        f"{min(refine):.1f}-{max(refine):.1f} ms more. "
        "Times are process CPU time on a shared, loaded 2-core machine: treat them as rough."
    )
    thr = pipeline_throughput()
    results["pipeline"] = thr
    lines += [
        "",
        "Streaming pipeline (steady-state test, frequency refinement, accumulation) on a stepped SDOF "
        f"record: "
        f"{thr['points']} points from {thr['data_s']:.0f} s of data in {thr['cpu_s']:.2f} s CPU "
        f"({100 * thr['cpu_per_data_s']:.1f}% of real time).",
    ]
    results["markdown"] = "\n".join(lines)
    return results


if __name__ == "__main__":
    print(run()["markdown"])
