"""Pressure steps at the valve's limit (issue 27): each step's time beside its physical limit, the way from a
target_zeta_a change to the first valid point, the accuracy of points measured while the tank gas relaxes,
and `make demo-identify`'s wall time with what each phase cost.

- **Steps** (the pressure loop closed on the plant ODE without ROS, ``sim.pressure_rig``; plant time): from
  rest to every other pressure of a grid between 1.1 and 5 bar and small steps at 1.1, 2 and 5 bar, on the
  nominal rig, and two steps each on drawn rigs (valve conductance 0.5-2x nominal per direction, the tanks'
  thermal time constant 20-60 s, transducer noise 100-400 Pa, loop delay 1-3 samples; the first step with
  the valve not yet learned). Settled: the true operating pressure within +-0.5 % from then on. Physical
  limit: the plant's own full-opening transfer (the valve-limited air-mass transfer) plus the loop's one
  sample and its delay (it cannot see the pressure arrive sooner, nor stop the valve sooner). Goals:
  settled within 1.5x the limit, overshoot <= 0.5 % of the step.
- **Points during the relaxation** (``sim.sweep_rig``: the same loop, LVDTs, the estimator pipeline; plant
  time): 17-point sweeps started the moment the pressure landed, after 2.0 -> 2.41 bar and 1.2 -> 3.5 bar,
  and at rest as the control; each point against the physical theory at the operating point it reports
  (coverage of its 95 % interval, bias), and, for comparison, at the pressure alone (the gas assumed at the
  wall temperature, as before). Also at a 0.5 mm stroke, where the plant is linear enough for the
  estimator's own goals (coverage 94-96 %, bias < 1e-4) to be the test.
- **Graph** (`airdamper sweep --sim`, real processes, real time): timing.json of a sweep after 2.0 -> 2.41
  bar and after 1.2 -> 3.5 bar: from the target change to the first valid point, beside its limit (the
  valve-limited step plus the point's settle and minimum window). Goals: <= 30 s and <= 45 s.
- **demo-identify** (the Makefile's command, real time): wall time (goal <= 6 min) and tune.json's phases.
"""

from __future__ import annotations

import json
import math
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
GRID_PA = (1.1e5, 1.2e5, 1.5e5, 2.0e5, 2.41e5, 3.0e5, 3.5e5, 4.2e5, 5.0e5)
SMALL_STEPS = (
    (1.1e5, 1.13e5),
    (1.13e5, 1.1e5),
    (2.0e5, 2.04e5),
    (2.04e5, 2.0e5),
    (4.9e5, 5.0e5),
    (5.0e5, 4.9e5),
)
DRAWN_RIGS = 40
PERIOD_S = 0.01
RELAXATION_SEEDS = {0.5e-3: 120, 1.5e-3: 24}  # sweeps per case, by stroke: at 0.5 mm the estimator's own
# goals are the test, and 120 x 17 points put a coverage of 95 % within +-0.5 points (one std)


# ---- steps ----------------------------------------------------------------------------------------------
def _plant(fill: float = 1.0, vent: float = 1.0, tau_s: float = 40.0) -> Any:
    from airdamper_rig.model.plant import PlantConfig
    from airdamper_rig.model.pneumatics import VALVE_CONDUCTANCE_M3_PER_S_PA as C

    return PlantConfig(
        fill_conductance_m3_per_s_pa=fill * C,
        vent_conductance_m3_per_s_pa=vent * C,
        thermal_time_constant_s=tau_s,
    )


def plant_full_opening_s(config: Any, p0: float, p1: float) -> float:
    """The plant's own full-opening time from p0 until its operating pressure reaches p1 [s]."""
    from airdamper_rig.model.plant import Plant, PlantInputs

    plant, command, t = Plant(config, p0), 1.0 if p1 > p0 else -1.0, 0.0
    while (p1 - float(plant.operating_pressure_pa())) * command > 0.0:
        t += 1e-3
        plant.advance(t, PlantInputs(valve_command=command))
    return t


def one_step(rig: Any, p1: float) -> dict[str, float]:
    """Step the rig from its pressure now to p1: settle time, limit, ratio, overshoot (truth)."""
    from airdamper_rig.control.pressure_steps import STEP_BAND

    p0 = rig.samples[-1].pressure_pa
    valve_s = plant_full_opening_s(rig.plant, p0, p1)
    limit = valve_s + PERIOD_S * (1 + rig.delay_samples)
    start = len(rig.samples)
    rig.set_setpoint(p1)
    rig.run(3.0 * limit + 3.0)
    pressure = np.array([s.pressure_pa for s in rig.samples[start:]])
    outside = np.flatnonzero(np.abs(pressure - p1) > STEP_BAND * p1)
    settled = (outside[-1] + 1) * PERIOD_S if outside.size else 0.0
    overshoot = max(0.0, float(np.max((pressure - p1) * math.copysign(1.0, p1 - p0)))) / abs(p1 - p0)
    reported = rig.loop.take_settled_steps()
    return {
        "from_pa": p0,
        "to_pa": p1,
        "valve_limited_s": valve_s,
        "limit_s": limit,
        "settled_s": settled,
        "ratio": settled / limit,
        "overshoot": overshoot,
        "reported_s": reported[-1].settled_s if reported else math.nan,
        "reported_limit_s": reported[-1].limit_s if reported else math.nan,
        "faults": rig.loop.faults,
    }


def steps() -> dict[str, Any]:
    from airdamper_rig.model.sensors import PressureSensorConfig
    from airdamper_rig.sim.pressure_rig import PressureRig

    nominal = []
    pairs = [(a, b) for a in GRID_PA for b in GRID_PA if a != b] + list(SMALL_STEPS)
    for i, (p0, p1) in enumerate(pairs):
        rig = PressureRig(p0, p0_pa=p0, plant=_plant(), seed=i).run(3.0)
        nominal.append(one_step(rig, p1))
    drawn = []
    rng = np.random.default_rng(27)
    for i in range(DRAWN_RIGS):
        fill, vent = np.exp(rng.uniform(math.log(0.5), math.log(2.0), 2))
        p0, p1, p2 = (float(p) for p in rng.uniform(1.1e5, 5.0e5, 3))
        rig = PressureRig(
            p0,
            p0_pa=p0,
            plant=_plant(fill, vent, float(rng.uniform(20.0, 60.0))),
            sensor=PressureSensorConfig(noise_rms_pa=float(rng.uniform(100.0, 400.0))),
            delay_samples=int(rng.integers(1, 4)),
            seed=1000 + i,
        ).run(3.0)
        for k, target in enumerate((p1, p2)):
            drawn.append({**one_step(rig, target), "learned": k == 1, "fill_scale": fill, "vent_scale": vent})
    return {"nominal": nominal, "drawn": drawn}


def _step_stats(rows: list[dict[str, Any]]) -> dict[str, float]:
    ratio = np.array([r["ratio"] for r in rows])
    over = np.array([r["overshoot"] for r in rows])
    return {
        "steps": len(rows),
        "ratio_median": float(np.median(ratio)),
        "ratio_p95": float(np.percentile(ratio, 95)),
        "ratio_max": float(ratio.max()),
        "overshoot_max": float(over.max()),
        "within_goals": int(np.sum((ratio <= 1.5) & (over <= 0.005))),
        "faults": int(sum(r["faults"] for r in rows)),
    }


# ---- points during the relaxation -----------------------------------------------------------------------
RELAXATION_CASES = (  # name, from, to, stroke [m]
    ("at rest, 2.41 bar (control)", 2.41e5, 2.41e5, 1.5e-3),
    ("after 2.0 -> 2.41 bar", 2.0e5, 2.41e5, 1.5e-3),
    ("after 1.2 -> 3.5 bar", 1.2e5, 3.5e5, 1.5e-3),
    ("at rest, 2.41 bar, 0.5 mm stroke (control)", 2.41e5, 2.41e5, 0.5e-3),
    ("after 2.0 -> 2.41 bar, 0.5 mm stroke", 2.0e5, 2.41e5, 0.5e-3),
    ("after 1.2 -> 3.5 bar, 0.5 mm stroke", 1.2e5, 3.5e5, 0.5e-3),
)


def relaxation_sweep(p0: float, p1: float, stroke_m: float, seed: int) -> tuple[float, list[Any]]:
    """(plant seconds from the target change to the first point's window end, the 17 measured points):
    a sweep started the moment the loop reports the pressure landed."""
    from dataclasses import replace

    from airdamper_rig.estimation.sweep_plan import DEFAULT_LAMBDAS, matches
    from airdamper_rig.sim.pressure_rig import PressureRig
    from airdamper_rig.sim.sweep_rig import SweepRig

    rig = SweepRig(
        PressureRig(p0, p0_pa=p0, plant=replace(_plant(), eccentricity_m=stroke_m), seed=seed), seed=seed
    )
    rig.run(3.0)
    changed = rig.t_s
    if p1 != p0:
        rig.pressure.set_setpoint(p1)
        while rig.pressure.loop.steps.last is None and rig.t_s < changed + 60.0:
            rig.step()
    points = []
    f1 = rig.pressure.plant.geometry.natural_frequency_hz
    for lam in DEFAULT_LAMBDAS:
        rig.target_hz = lam * f1
        got, deadline = None, rig.t_s + 60.0
        while got is None and rig.t_s < deadline:
            got = next((m for m in rig.step() if matches(m.point.frequency_hz, rig.target_hz)), None)
        if got is not None:
            points.append(got)
    first = points[0].point.t_end_s - changed if points else math.nan
    return first, points


def _point_errors(measured: Any, geometry: Any) -> dict[str, float]:
    from airdamper_rig.estimation.sweep_plan import physical_mt1
    from airdamper_rig.model.damper import k_at_pressure, zeta_a_at_pressure
    from airdamper_rig.model.thermal import operating_point_frf

    p = measured.point
    row = {"lambda": p.frequency_hz / geometry.natural_frequency_hz, "k": p.k, "zeta_a": p.zeta_a}
    theory = physical_mt1({**row, "pressure_pa": p.pressure_pa}, geometry)
    k0, z0 = float(k_at_pressure(geometry, p.pressure_pa)), float(zeta_a_at_pressure(geometry, p.pressure_pa))
    at_wall = float(
        abs(
            complex(
                operating_point_frf(
                    row["lambda"], k0, z0, geometry.system_damping_ratio, geometry.tank_volume_ratio
                )
            )
        )
    )
    return {
        "lambda": row["lambda"],
        "error": p.mt1 / theory - 1.0,
        "z": (p.mt1 - theory) / p.mt1_std,
        "error_at_wall": p.mt1 / at_wall - 1.0,
        "z_at_wall": (p.mt1 - at_wall) / p.mt1_std,
        "gas_excess": measured.true_temperature_ratio - 1.0,
    }


def _relaxation_points(case: tuple[float, float, float, int]) -> tuple[float, list[dict[str, float]]]:
    """One seed of a relaxation case (p0, p1, stroke, seed): (first point's time, each point's errors)."""
    from airdamper_rig.model.geometry import DEFAULT_GEOMETRY

    first, points = relaxation_sweep(*case)
    return first, [_point_errors(m, DEFAULT_GEOMETRY) for m in points]


def relaxation() -> dict[str, Any]:
    from concurrent.futures import ProcessPoolExecutor

    out: dict[str, Any] = {}
    with ProcessPoolExecutor(os.cpu_count()) as pool:  # plant time: the sweeps are independent
        for name, p0, p1, stroke in RELAXATION_CASES:
            start = time.perf_counter()
            seeds = RELAXATION_SEEDS[stroke]
            runs = list(pool.map(_relaxation_points, [(p0, p1, stroke, seed) for seed in range(seeds)]))
            firsts = [first for first, _ in runs]
            rows = [row for _, points in runs for row in points]
            e = np.array([r["error"] for r in rows])
            z = np.array([r["z"] for r in rows])
            covered = float(np.mean(np.abs(z) <= 1.96))
            out[name] = {
                "sweeps": seeds,
                "points": len(rows),
                "first_point_s": float(np.mean(firsts)),
                "coverage_95": covered,
                "coverage_95_se": math.sqrt(covered * (1.0 - covered) / len(rows)),
                "rms_z": float(np.sqrt(np.mean(z**2))),
                "bias": float(e.mean()),
                "bias_se": float(e.std() / math.sqrt(e.size)),
                "max_abs_z": float(np.max(np.abs(z))),
                "coverage_95_at_wall_temperature": float(
                    np.mean(np.abs([r["z_at_wall"] for r in rows]) <= 1.96)
                ),
                "bias_at_wall_temperature": float(np.mean([r["error_at_wall"] for r in rows])),
                "max_gas_excess": float(np.max(np.abs([r["gas_excess"] for r in rows]))),
                "wall_s": round(time.perf_counter() - start, 1),
            }
    return out


# ---- the graph ------------------------------------------------------------------------------------------
def _env() -> dict[str, str]:
    return dict(
        os.environ,
        ROS_DOMAIN_ID=str(random.SystemRandom().randint(1, 101)),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
    )


def _airdamper(*args: str) -> list[str]:
    return [str(Path(sys.executable).parent / "airdamper"), *args]


GRAPH_RUNS = (  # name, start pressure [Pa], target pressure
    ("2.0 -> 2.41 bar (--zeta-a 0.30)", 2.0e5, 2.41e5),
    ("1.2 -> 3.5 bar", 1.2e5, 3.5e5),
)


def graph_sweep(start_pa: float, target_pa: float, out: Path) -> dict[str, Any]:
    from airdamper_rig.model.damper import zeta_a_at_pressure
    from airdamper_rig.model.geometry import DEFAULT_GEOMETRY

    params = out.parent / f"{out.name}.yaml"
    start_zeta = float(zeta_a_at_pressure(DEFAULT_GEOMETRY, start_pa))
    params.write_text(
        f"sim_plant:\n  ros__parameters:\n    initial_pressure_pa: {start_pa}\n"
        f"pressure_controller:\n  ros__parameters:\n    target_zeta_a: {start_zeta!r}\n"
    )
    zeta = float(zeta_a_at_pressure(DEFAULT_GEOMETRY, target_pa))
    cmd = _airdamper("sweep", "--sim", "--params", str(params), "--zeta-a", repr(zeta), "--out", str(out))
    timing = out / "timing.json"
    result = _timed_run(cmd, timing, timeout_s=1800)
    if "error" in result:
        return result
    result.update(json.loads(timing.read_text()))
    from airdamper_rig.estimation.curve import read_curve_csv
    from airdamper_rig.estimation.sweep_plan import physical_mt1

    rows = read_curve_csv(out / "curve.csv")
    errors = [r["mt1"] / physical_mt1(r, DEFAULT_GEOMETRY) - 1.0 for r in rows]
    z = [(r["mt1"] - physical_mt1(r, DEFAULT_GEOMETRY)) / r["mt1_std"] for r in rows]
    result.update(
        points=len(rows), max_abs_error=float(np.max(np.abs(errors))), max_abs_z=float(np.max(np.abs(z)))
    )
    return result


def _timed_run(cmd: list[str], product: Path, timeout_s: float) -> dict[str, Any]:
    """Run ``cmd`` from the repository: its wall time [s] and exit code, and its stderr's tail as
    ``error`` when it did not write ``product``."""
    started = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=timeout_s, cwd=REPO)
    result: dict[str, Any] = {
        "wall_time_s": round(time.perf_counter() - started, 1),
        "exit_code": proc.returncode,
    }
    if not product.is_file():
        result["error"] = proc.stderr[-2000:]
    return result


def demo_identify(out: Path) -> dict[str, Any]:
    """`make demo-identify`'s command (the Makefile's line) into ``out``: wall time and tune.json."""
    cmd = _airdamper(
        "tune", "--sim", "--criterion", "hinf", "--params", str(REPO / "config" / "sim_stiff_rig.yaml"),
        "--identify-pa", "120000,350000", "--out", str(out),
    )  # fmt: skip
    summary = out / "tune.json"
    result = _timed_run(cmd, summary, timeout_s=3600)
    if "error" in result:
        return result
    tune = json.loads(summary.read_text())
    result.update(
        phases=tune.get("phases"),
        pressure_pa=tune["pressure_pa"],
        identified=tune["identified"],
        tuned_peak=tune["tuned"]["measured_peak"],
        predicted_peak=tune["tuned"]["predicted_peak"],
    )
    return result


def _guarded(section: Any, *args: Any) -> dict[str, Any]:
    """A real-time section's result, or what went wrong in it (the other sections still run)."""
    try:
        return dict(section(*args))
    except Exception as exc:  # reported in the results, not lost
        return {"wall_time_s": math.nan, "exit_code": -1, "error": f"{type(exc).__name__}: {exc}"}


# ---- the report -----------------------------------------------------------------------------------------
def run() -> dict[str, Any]:
    """The real-time sections first (they depend on the graph and fail soonest), then the plant-time ones."""
    result: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="bench_pressure_") as tmp:
        result["graph"] = {
            name: _guarded(graph_sweep, p0, p1, Path(tmp) / f"sweep{i}")
            for i, (name, p0, p1) in enumerate(GRAPH_RUNS)
        }
        result["demo_identify"] = _guarded(demo_identify, Path(tmp) / "tune")
    result["steps"] = steps()
    result["step_stats"] = {name: _step_stats(rows) for name, rows in result["steps"].items()}
    result["relaxation"] = relaxation()
    result["markdown"] = markdown(result)
    return result


def _table(intro: str, columns: list[str], rows: list[str]) -> list[str]:
    """A markdown table under its one-paragraph ``intro``: the header of ``columns``, then ``rows``."""
    return [intro, "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns), *rows]


def _step_rows(result: dict[str, Any]) -> list[str]:
    rows = []
    for name, s in result["step_stats"].items():
        ratios = f"{s['ratio_median']:.2f} / {s['ratio_p95']:.2f} / {s['ratio_max']:.2f}"
        rows.append(
            f"| {name} | {s['steps']} | {ratios} | {100 * s['overshoot_max']:.2f} % | "
            f"{s['within_goals']}/{s['steps']} | {s['faults']} |"
        )
    return _table(
        "Steps (the loop on the plant ODE, plant time; limit = the plant's full-opening transfer + the "
        "loop's sample and delay; goal: within +-0.5 % in <= 1.5x the limit, overshoot <= 0.5 % of the "
        "step):",
        ["rigs", "steps", "ratio median / p95 / max", "overshoot max", "within goals", "faults"],
        rows,
    )


def _relaxation_rows(result: dict[str, Any]) -> list[str]:
    rows = []
    for name, r in result["relaxation"].items():
        coverage = (
            f"{100 * r['coverage_95']:.1f} +- {100 * r['coverage_95_se']:.1f} % "
            f"({100 * r['coverage_95_at_wall_temperature']:.1f} %)"
        )
        bias = f"{r['bias']:+.1e} +- {r['bias_se']:.0e} ({r['bias_at_wall_temperature']:+.1e})"
        rows.append(
            f"| {name} | {r['points']} | {r['first_point_s']:.1f} | {coverage} | {bias} | "
            f"{r['rms_z']:.3f} | {100 * r['max_gas_excess']:.1f} % |"
        )
    return _table(
        "Points measured while the tank gas relaxes (17-point sweeps from the moment the pressure landed; "
        "theory at each point's reported operating point; in brackets: at the pressure alone, the gas "
        "taken at the wall temperature):",
        [
            "case",
            "points",
            "first point after the change [plant s]",
            "95 % coverage (+- se)",
            "bias (+- se)",
            "rms z",
            "largest gas excess",
        ],
        rows,
    )


def _graph_rows(result: dict[str, Any]) -> list[str]:
    rows = []
    for name, g in result["graph"].items():
        if "first_point_s" not in g:
            rows.append(f"| {name} | failed (exit {g['exit_code']}) | | | | | | {g['wall_time_s']} |")
            continue
        times = f"{g['pressure_landed_s']:.2f} | {g['valve_limited_s']:.2f} | {g['first_point_s']:.2f}"
        accuracy = f"{g['points']}, {100 * g['max_abs_error']:.3f} %, {g['max_abs_z']:.1f}"
        rows.append(
            f"| {name} | {times} | {g['first_point_limit_s']:.2f} | {g['ratio']:.2f} | {accuracy} | "
            f"{g['wall_time_s']} |"
        )
    return _table(
        "The graph (`airdamper sweep --sim`, real time): from the target change to the first valid point "
        "(goals: <= 30 s for 2.0 -> 2.41 bar, <= 45 s for 1.2 -> 3.5 bar):",
        [
            "change",
            "landed [s]",
            "valve-limited [s]",
            "first point [s]",
            "its limit [s]",
            "ratio",
            "points, max error, max abs z",
            "wall [s]",
        ],
        rows,
    )


def _demo_rows(result: dict[str, Any]) -> list[str]:
    d = result["demo_identify"]
    lines = [
        f"`make demo-identify` (real time; goal <= 6 min): {d['wall_time_s']:.0f} s wall, "
        f"exit {d['exit_code']}"
    ]
    phases = d.get("phases") or {}
    lines += [f"- {phase}: {seconds:.1f} s" for phase, seconds in phases.get("wall_s", {}).items()]
    for sweep_name, entry in phases.get("sweeps_plant_s", {}).items():
        if entry:
            lines.append(
                f"- {sweep_name} (plant time): pressure landed {entry['pressure_landed_s']:.2f} s after its "
                f"target change (valve-limited {entry['valve_limited_s']:.2f} s), first point "
                f"{entry['first_point_s']:.2f} s (ratio {entry['ratio']:.2f}), sweep "
                f"{entry.get('sweep_s', math.nan):.1f} s"
            )
    return lines


def markdown(result: dict[str, Any]) -> str:
    return "\n".join(
        [
            *_step_rows(result),
            "",
            *_relaxation_rows(result),
            "",
            *_graph_rows(result),
            "",
            *_demo_rows(result),
        ]
    )
