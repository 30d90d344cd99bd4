"""Identification accuracy and 95 % interval coverage over repeated synthetic curves, and tuning's loss.

Synthetic curves: the default 17-point sweep (nominal lambda 0.5-2.0), the exact physical FRF of a rig that
differs from nominal plus Gaussian noise of 0.03 % on Mt1 and 0.03 % rad on the phase (what the estimator
reaches on the sim), deterministic seeds. Goals (issue 12): f1 within 0.5 %, zeta1 within 5 %, k and zeta_a
within 3 %; coverage 93-97 %; the chosen pressure's true peak within 0.5 % of the best reachable one.
"""

from __future__ import annotations

import time

import numpy as np

from airdamper_rig.estimation.identification import PARAMETERS, fit_curves, rig_parameters, synthetic_curve
from airdamper_rig.model import optima
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.tuning import plan_tuning, predict

NOMINAL = RigGeometry()
LAMBDAS = (0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 1.3, 1.4, 1.6, 1.8, 2.0)
FREQUENCIES_HZ = np.array(LAMBDAS) * NOMINAL.natural_frequency_hz
STIFF = {"spring_rate_n_per_m": 1515.6, "system_damping_ratio": 0.10}
RIGS = {
    "spring +56 %, zeta1 0.10": NOMINAL.replace(**STIFF),
    "+ d_pipe 2.7 mm": NOMINAL.replace(**STIFF, pipe_diameter_m=2.7e-3),
    "+ d_pipe 1.8 mm": NOMINAL.replace(**STIFF, pipe_diameter_m=1.8e-3),
}
PRESSURE_SETS = {"one curve, 2 bar": (2e5,), "joint, 2 + 3.5 bar": (2e5, 3.5e5)}
GOALS = {"natural_frequency_hz": 0.005, "system_damping_ratio": 0.05, "k": 0.03, "zeta_a": 0.03}
SHORT = {"natural_frequency_hz": "f1", "system_damping_ratio": "zeta1", "k": "k", "zeta_a": "zeta_a"}
REPEATS = {"one curve, 2 bar": 1000, "joint, 2 + 3.5 bar": 400}
WINDOW = (101325.0, 600000.0)
TUNING_RIGS = {
    "hinf": NOMINAL.replace(**STIFF, pipe_diameter_m=1.8e-3),
    "lambda1": NOMINAL.replace(**STIFF, pipe_diameter_m=2.1e-3),
}
TUNING_REPEATS = 200


def _identification_case(rig_name: str, set_name: str) -> dict:
    rig, pressures = RIGS[rig_name], PRESSURE_SETS[set_name]
    true = rig_parameters(rig, pressures[0])
    rng = np.random.default_rng(20261214)
    errors = {n: [] for n in PARAMETERS}
    inside = dict.fromkeys(PARAMETERS, 0)
    runs = REPEATS[set_name]
    cpu = time.process_time()
    for _ in range(runs):
        result = fit_curves([synthetic_curve(rig, p, FREQUENCIES_HZ, rng) for p in pressures], NOMINAL)
        for name in PARAMETERS:
            e = result.parameters[name]
            errors[name].append(e.value / true[name] - 1.0)
            inside[name] += e.ci95[0] <= true[name] <= e.ci95[1]
    cpu = time.process_time() - cpu
    row = {
        "rig": rig_name,
        "curves": set_name,
        "runs": runs,
        "fit_ms": 1e3 * cpu / runs,
        "free": list(result.free),
    }
    for name in PARAMETERS:
        abs_err = np.abs(errors[name])
        row[name] = {
            "coverage": inside[name] / runs,
            "p95_error_pct": 100 * float(np.percentile(abs_err, 95)),
            "max_error_pct": 100 * float(abs_err.max()),
            "within_goal": float(np.mean(abs_err <= GOALS[name])),
        }
    return row


def _tuning_case(criterion: str) -> dict:
    rig = TUNING_RIGS[criterion]
    best = optima.best_pressure(rig, *WINDOW, criterion=criterion, model="physical")
    nominal_choice = optima.best_pressure(NOMINAL, *WINDOW, criterion=criterion, model="physical")

    def value(pressure: float) -> float:
        p = predict(rig, pressure)
        return p.peak_mt1 if criterion == "hinf" else p.mt1_at_lambda1

    optimum = value(best.pressure_pa)
    rng = np.random.default_rng(77)
    excess = []
    for _ in range(TUNING_REPEATS):
        result = fit_curves([synthetic_curve(rig, 2e5, FREQUENCIES_HZ, rng)], NOMINAL)
        plan = plan_tuning(result.geometry, NOMINAL, *WINDOW, 2e5, criterion=criterion)
        excess.append(value(plan.chosen.pressure_pa) / optimum - 1.0)
    return {
        "criterion": criterion,
        "rig": f"spring +56 %, zeta1 0.10, d_pipe {rig.pipe_diameter_m * 1e3:g} mm",
        "best_pressure_pa": best.pressure_pa,
        "nominal_choice_pa": nominal_choice.pressure_pa,
        "nominal_choice_excess_pct": 100 * (value(nominal_choice.pressure_pa) / optimum - 1.0),
        "median_excess_pct": 100 * float(np.median(excess)),
        "max_excess_pct": 100 * float(np.max(excess)),
        "runs": TUNING_REPEATS,
    }


def run() -> dict:
    identification = [_identification_case(r, s) for r in RIGS for s in PRESSURE_SETS]
    tuning = [_tuning_case(c) for c in TUNING_RIGS]
    lines = [
        "Synthetic curves (17 points, 0.03 % noise), deterministic seeds. Coverage of the 95 % interval "
        "and the 95th-percentile relative error per parameter (goal: f1 0.5 %, zeta1 5 %, k and zeta_a "
        "3 %; coverage 93-97 %).",
        "",
        "| rig | curves | runs | "
        + " | ".join(f"{SHORT[n]} coverage / p95 err" for n in PARAMETERS)
        + " | fit [ms] |",
        "|---|---|---|" + "---|" * len(PARAMETERS) + "---|",
    ]
    for row in identification:
        cells = [f"{100 * row[n]['coverage']:.1f} % / {row[n]['p95_error_pct']:.3g} %" for n in PARAMETERS]
        lines.append(
            f"| {row['rig']} | {row['curves']} | {row['runs']} | "
            + " | ".join(cells)
            + f" | {row['fit_ms']:.0f} |"
        )
    lines += [
        "",
        "Tuning on the identified rig (one curve at 2 bar each time): true criterion at the chosen pressure "
        "over the best reachable (goal <= 0.5 %), against what the nominal geometry would choose.",
        "",
        "| criterion | rig | best pressure | nominal choice (excess) | chosen: median / max excess | runs |",
        "|---|---|---|---|---|---|",
    ]
    for t in tuning:
        lines.append(
            f"| {t['criterion']} | {t['rig']} | {t['best_pressure_pa']:.0f} Pa | "
            f"{t['nominal_choice_pa']:.0f} Pa ({t['nominal_choice_excess_pct']:.2f} %) | "
            f"{t['median_excess_pct']:.4f} % / {t['max_excess_pct']:.4f} % | {t['runs']} |"
        )
    return {"identification": identification, "tuning": tuning, "markdown": "\n".join(lines)}
