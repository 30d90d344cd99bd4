"""Estimator benchmark.

1. The sine fit vs sdynpy's harmonic_mag_phase vs scipy Welch H1 on identical steady synthetic records with
   known truth (white noise, 12-bit quantisation, harmonics, two board clocks with different rates and
   sample instants, optionally a slow drift): variance of Mt1 and phase over the Cramer-Rao bound, bias,
   95% interval coverage and time per point. sdynpy 0.23.0 (bench/requirements-nodeps.txt, installed with
   --no-deps by `make bench`) is loaded module-by-module so its GUI dependencies are never imported.
2. The whole pipeline (dwell policy, settle prediction, transient-aware fit) in a Monte Carlo on stepped
   records with real transients: the physical three-element model at the default operating point, the cam
   ramped at 5 Hz/s behind a 0.3 s motor lag, LVDTs at 250 Hz and at 1 kHz with their noise out of a 250 Hz
   conditioner bandwidth; coverage, bias and var/CRB of the window used.
3. Short dwells: 5-s dwells at 2.0-4.4 Hz after steps (1 kHz LVDTs), and the shortest dwell with a point.
4. The physical limit per point of the default sweep (settle from the poles + minimum window).
Trials: AIRDAMPER_BENCH_TRIALS (default 1000; the stepped Monte Carlo runs a quarter of them, 5 dwells each).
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
from airdamper_rig.estimation.settle import DriveTail, DwellTransient, PlantModel
from airdamper_rig.estimation.sinefit import Z95, fit_sine, refine_frequency, transfer
from airdamper_rig.estimation.sweep_plan import DEFAULT_LAMBDAS
from airdamper_rig.estimation.synthetic import (
    Drive,
    Record,
    StreamSpec,
    feed_stepped_record,
    sdof_step_record,
    steady_record,
    stepped_record,
)
from airdamper_rig.model.damper import damper_properties
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.poles import frf_polynomials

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


GEOMETRY = RigGeometry()
PRESSURE_PA = 2.0e5  # the default operating point: k 0.40, zeta_a 0.33
SWEEP_DRIVE = Drive(ramp_hz_per_s=5.0, motor_time_constant_s=0.3)  # cam_motor's ramp, the sim's motor lag
STEPPED_LAMBDAS = (0.8, 1.0, 1.1, 1.3, 2.0)
STEPPED_DWELLS_S = (6.0, 4.0, 4.0, 4.0, 4.0)  # the first comes from rest-near (0.85 lambda) and rings longest
CONFIGS = {"transient-aware (default)": {}, "plain sine fit": {"transient_fit": False}}


def _plant_transfer() -> tuple[np.ndarray, np.ndarray]:
    props = damper_properties(GEOMETRY, PRESSURE_PA)
    return frf_polynomials(
        "physical",
        float(props.k),
        float(props.zeta_a),
        GEOMETRY.system_damping_ratio,
        GEOMETRY.tank_volume_ratio,
    )


CONDITIONER_BANDWIDTH_HZ = 250.0  # the LVDT noise comes through it (PHYSICS.md: 200-300 Hz)


def _stepped_points(
    rng: np.random.Generator, frequencies_hz: list[float], dwell_s: list[float], config: dict, rate_hz: float
) -> tuple[list[dict[str, float]], list[Any]]:
    """One stepped record through the whole pipeline: per point its error, z scores, its window's CRB
    (of the long-run noise variance: at 1 kHz the conditioner's noise is correlated between samples)."""
    noise = {"rate_hz": rate_hz, "bandwidth_hz": CONDITIONER_BANDWIDTH_HZ}
    base = StreamSpec(**noise, harmonics={2: 0.01})
    sprung = StreamSpec(**noise, clock_offset_s=1.3e-3, clock_drift_ppm=40.0)
    sr = stepped_record(
        rng, frequencies_hz=frequencies_hz, dwell_s=dwell_s, transfer=_plant_transfer(),
        natural_frequency_hz=GEOMETRY.natural_frequency_hz, drive=SWEEP_DRIVE, base=base, sprung=sprung,
        start_hz=0.85 * frequencies_hz[0],
    )  # fmt: skip
    pipe = TransmissibilityPipeline(
        EstimatorConfig(natural_frequency_hz=GEOMETRY.natural_frequency_hz, **config), GEOMETRY
    )
    points, dwells = feed_stepped_record(pipe, sr, pressure_pa=PRESSURE_PA)
    out = []
    a_u = sr.record.base_amplitude_m
    for p in points:
        j = int(np.argmin([abs(p.frequency_hz - f) for f in frequencies_hz]))
        h = sr.truth[j]
        phase_err = math.remainder(math.radians(p.phase_deg) - float(np.angle(h)), 2.0 * math.pi)
        crb = 2.0 * base.long_run_var_m2 / (p.n_base * a_u**2) + 2.0 * sprung.long_run_var_m2 / (
            p.n_sprung * (abs(h) * a_u) ** 2
        )
        out.append({
            "dwell": j, "rel_error": p.mt1 / abs(h) - 1.0, "z": (p.mt1 - abs(h)) / p.mt1_std,
            "phase_error_rad": phase_err, "z_phase": phase_err / math.radians(p.phase_std_deg), "crb": crb,
            "time_to_point_s": p.t_end_s - float(sr.edges_s[j]), "window_s": p.t_end_s - p.t_start_s,
        })  # fmt: skip
    return out, dwells


STEPPED_RUNS = {  # name: (estimator config, LVDT rate [Hz])
    "transient-aware (default), 250 Hz": (CONFIGS["transient-aware (default)"], 250.0),
    "plain sine fit, 250 Hz": (CONFIGS["plain sine fit"], 250.0),
    "transient-aware (default), 1 kHz": (CONFIGS["transient-aware (default)"], 1000.0),
}


def stepped_monte_carlo(trials: int) -> dict[str, Any]:
    """Coverage, bias and var/CRB of the whole pipeline on stepped records with real transients."""
    f1 = GEOMETRY.natural_frequency_hz
    freqs = [lam * f1 for lam in STEPPED_LAMBDAS]
    results: dict[str, Any] = {}
    for name, (config, rate_hz) in STEPPED_RUNS.items():
        rng = np.random.default_rng(77)
        rows, lost = [], 0
        start = time.process_time()
        for _ in range(trials):
            pts, dwells = _stepped_points(rng, freqs, list(STEPPED_DWELLS_S), config, rate_hz)
            rows += pts
            lost += sum(not d.point for d in dwells)
        e = np.array([r["rel_error"] for r in rows])
        crb = np.array([r["crb"] for r in rows])
        per_lambda = {}
        for j, lam in enumerate(STEPPED_LAMBDAS):
            sel = [r for r in rows if r["dwell"] == j]
            ej = np.array([r["rel_error"] for r in sel])
            per_lambda[str(lam)] = {
                "points": len(sel),
                "bias": float(ej.mean()),
                "var_over_crb": float(np.mean(ej**2 / np.array([r["crb"] for r in sel]))),
                "coverage_95": float(np.mean([abs(r["z"]) <= Z95 for r in sel])),
                "time_to_point_s": float(np.mean([r["time_to_point_s"] for r in sel])),
            }
        results[name] = {
            "trials": trials,
            "points": len(rows),
            "dwells_without_point": lost,
            "coverage_95": float(np.mean(np.abs([r["z"] for r in rows]) <= Z95)),
            "phase_coverage_95": float(np.mean(np.abs([r["z_phase"] for r in rows]) <= Z95)),
            "bias": float(e.mean()),
            "bias_se": float(e.std() / math.sqrt(e.size)),
            "var_over_crb": float(np.mean(e**2 / crb)),
            "max_abs_error": float(np.max(np.abs(e))),
            "time_to_point_s": float(np.mean([r["time_to_point_s"] for r in rows])),
            "cpu_s": time.process_time() - start,
            "per_lambda": per_lambda,
        }
    return results


SHORT_FREQUENCIES_HZ = (2.0, 2.4, 2.8, 3.2, 3.6, 4.0, 4.4)
SHORT_SCAN_S = (2.0, 2.25, 2.5, 2.75, 3.0, 3.5, 4.0, 5.0)


def short_dwells() -> dict[str, Any]:
    """5-s dwells at 2.0-4.4 Hz after steps (10-22 cycles, 1 kHz LVDTs); and per frequency the shortest
    dwell (of SHORT_SCAN_S) that still gives a point."""
    freqs = list(SHORT_FREQUENCIES_HZ)
    out: dict[str, Any] = {}
    for name, config in CONFIGS.items():
        pts, dwells = _stepped_points(np.random.default_rng(5), freqs, [5.0] * len(freqs), config, 1000.0)
        shortest: dict[str, float] = {}
        for dwell in SHORT_SCAN_S:
            got, _ = _stepped_points(np.random.default_rng(6), freqs, [dwell] * len(freqs), config, 1000.0)
            for r in got:
                shortest.setdefault(str(freqs[r["dwell"]]), dwell)
        out[name] = {
            "points": len(pts),
            "dwells": len(freqs),
            "errors": {str(freqs[r["dwell"]]): r["rel_error"] for r in pts},
            "max_abs_error": max((abs(r["rel_error"]) for r in pts), default=math.nan),
            "reasons": [d.reason for d in dwells if not d.point],
            "shortest_dwell_s": shortest,
        }
    return out


def physical_limit() -> list[dict[str, float]]:
    """Per point of the default sweep: the model's settle time after the step from the previous lambda
    (both fits; the drive tail a 0.3 s lag after the step) and the minimum window; their sum is the
    physical limit (precision aside)."""
    config = EstimatorConfig(natural_frequency_hz=GEOMETRY.natural_frequency_hz)
    props = damper_properties(GEOMETRY, PRESSURE_PA)
    plant = PlantModel.at(GEOMETRY, GEOMETRY.natural_frequency_hz, float(props.k), float(props.zeta_a))
    rows = []
    previous = 0.0
    for lam in DEFAULT_LAMBDAS:
        f = lam * GEOMETRY.natural_frequency_hz
        window = config.min_window_cycles / f
        # at the midpoint crossing the lag still has half the step to go: delta = (f_prev - f) / 2
        tail = DriveTail(
            0.0, 0.5 * (previous - f) if previous else -0.5 * f, 1.0 / SWEEP_DRIVE.motor_time_constant_s
        )
        tr = DwellTransient(f, 0.0, plant, plant.step(previous, f), tail)
        plans = {
            fit: tr.plan(fit, config.settle_bias_rel, window, config.max_variance_inflation)
            for fit in (True, False)
        }
        rows.append({
            "lambda": lam, "frequency_hz": f,
            "settle_s": plans[True].settle_s, "window_s": plans[True].window_s,
            "limit_s": plans[True].settle_s + plans[True].window_s,
            "plain_settle_s": plans[False].settle_s,
            "plain_limit_s": plans[False].settle_s + plans[False].window_s,
        })  # fmt: skip
        previous = f
    return rows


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
    trials_stepped = max(20, trials // 4)
    mc = stepped_monte_carlo(trials_stepped)
    results["stepped"] = mc
    lines += [
        "",
        f"Whole pipeline on stepped records with real transients ({trials_stepped} records x "
        f"{len(STEPPED_LAMBDAS)} dwells at lambda {', '.join(str(v) for v in STEPPED_LAMBDAS)}, "
        f"{', '.join(f'{v:g}' for v in STEPPED_DWELLS_S)} s each; physical three-element plant at k 0.40 / "
        "zeta_a 0.33; cam ramp 5 Hz/s behind a 0.3 s motor lag; LVDTs at 250 Hz or 1 kHz, 7 um out of a "
        "250 Hz conditioner bandwidth + 12-bit; the model knows the operating pressure). Goals: coverage "
        "94-96 %, |bias| < 1e-4, var/CRB <= 1.1 (CRB of the window used, with the noise's long-run "
        "variance: at 1 kHz neighbouring samples share 21 % of the conditioner's noise).",
        "",
        "| fit | points (dwells without) | coverage Mt1 / phase [%] | bias Mt1 (+/- se) | var/CRB "
        "| max error | command to point [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in mc.items():
        lines.append(
            f"| {name} | {r['points']} ({r['dwells_without_point']}) | {100 * r['coverage_95']:.1f} / "
            f"{100 * r['phase_coverage_95']:.1f} | {r['bias']:+.1e} (+/- {r['bias_se']:.0e}) | "
            f"{r['var_over_crb']:.3f} | {100 * r['max_abs_error']:.2f} % | {r['time_to_point_s']:.2f} |"
        )
    short = short_dwells()
    results["short_dwells"] = short
    lines += [
        "",
        "5-s dwells at 2.0-4.4 Hz after steps (10-22 cycles, 1 kHz LVDTs): error of each point; shortest "
        f"dwell of {', '.join(f'{v:g}' for v in SHORT_SCAN_S)} s that still gives a point.",
        "",
        "| fit | points | errors [%] | shortest dwell per frequency [s] |",
        "|---|---|---|---|",
    ]
    for name, r in short.items():
        errors = " ".join(f"{100 * e:+.3f}" for e in r["errors"].values())
        shortest = ", ".join(f"{f} Hz: {v:g}" for f, v in r["shortest_dwell_s"].items())
        lines.append(f"| {name} | {r['points']}/{r['dwells']} | {errors} | {shortest} |")
    limit = physical_limit()
    results["physical_limit"] = limit
    lines += [
        "",
        "Physical limit per point of the default sweep (model at k 0.40 / zeta_a 0.33; settle after the step "
        "from the previous lambda to a leftover bias of settle_bias_rel over the minimum window):",
        "",
        "| lambda | settle [s] | min window [s] | limit [s] | plain fit: settle / limit [s] |",
        "|---|---|---|---|---|",
    ]
    for r in limit:
        lines.append(
            f"| {r['lambda']:.2f} | {r['settle_s']:.2f} | {r['window_s']:.2f} | {r['limit_s']:.2f} | "
            f"{r['plain_settle_s']:.2f} / {r['plain_limit_s']:.2f} |"
        )
    total = sum(r["limit_s"] for r in limit[1:])
    lines.append(
        f"\nSum over points 2..{len(limit)}: {total:.1f} s ({total / (len(limit) - 1):.2f} s per point), "
        "plus the cam's arrival at each step's midpoint (about 0.2 s with the 0.3 s lag) and the sweep's "
        "reaction; precision (target_rel_std) does not bound these windows at the default 2e-3."
    )
    cams = cam_behaviours()
    results["cam_behaviours"] = cams
    lines += [
        "",
        "Cam behaviours it was not tuned to (issue 25): the property test's population, "
        f"{cams['dwells']} dwells from an independent generator (test/foreign_rig.py: ramps, lags, "
        "overshooting loops, ripple, speed noise to 0.5 %, encoder counts; "
        "test/test_estimation_cam_behaviours.py). Goals: >= 99.5 % of the eligible dwells give a point, "
        "Mt1 coverage 94-96 %, 0 points beyond 5 sigma.",
        "",
        "| eligible dwells with a point | Mt1 coverage [%] | phase coverage [%] / rms z | beyond 5 sigma "
        "| CPU per 5-dwell record [s] |",
        "|---|---|---|---|---|",
        f"| {cams['eligible_with_point']}/{cams['eligible']} ({100 * cams['eligible_share']:.2f} %) | "
        f"{100 * cams['coverage_mt1']:.1f} | {100 * cams['coverage_phase']:.1f} / "
        f"{cams['rms_z_phase']:.3f} | "
        f"{cams['mid_transient']} | {cams['cpu_per_record_s']:.2f} |",
    ]
    results["markdown"] = "\n".join(lines)
    return results


def cam_behaviours() -> dict[str, Any]:
    """The issue-25 property population through the pipeline (the test's harness and generator)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))
    import test_estimation_cam_behaviours as cb  # lives beside the tests

    start = time.process_time()
    outcomes = [o for seed in range(cb.FIRST_SEED, cb.FIRST_SEED + cb.RECORDS) for o in cb.run_record(seed)]
    cpu = (time.process_time() - start) / cb.RECORDS
    summary = cb.summarise(outcomes)
    return {**summary.__dict__, "eligible_share": summary.eligible_share, "cpu_per_record_s": cpu}


if __name__ == "__main__":
    print(run()["markdown"])
