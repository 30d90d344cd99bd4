"""The whole rig on its real firmware (issue 28): every board's AVR image under simavr in lockstep with the
plant, against the same rig on the Python emulators.

- **Sweep**: the default 17-point `airdamper sweep` on the all-firmware graph (`airdamper up --sim
  --firmware`, the sweep run against it), each point against the physical three-element theory at the
  operating point it reports, and its plant time against the same sweep on the emulators
  (`airdamper sweep --sim`, bench_sweep's run).
- **Real time and CPU** during that sweep: sim_plant's achieved real-time factor (its /diagnostics, every
  second), the samples the board nodes lost (their sequence gaps), and the cores each harness, sim_plant and
  every node used (/proc, over the sweep's measuring).
- **Cam speed** (no ROS): the cam image in lockstep with the plant's DC motor, a host ramping its setpoint as
  the cam_motor node does (control/cam.py CamSpeed, 5 Hz/s at 20 Hz): the true speed's error over 3 s of
  steady running at 1-6 Hz (rms of the instantaneous speed: mostly the once-per-revolution ripple of the cam's
  load torque; and the largest period mean, which the ripple does not reach), and a sweep step's settling
  (ramp end until the period-mean speed stays within 0.1 %) beside the settle time the estimator predicted
  for the firmware sweep's dwells.
- **Pressure**: the pressure_controller node (the host PID) against the firmware pressure board and against
  the emulator: holding 2.0 bar (target_zeta_a 0.33) and the step to 2.41 bar (0.30), the true operating
  pressure from /sim/ground_truth.
- **Tune**: `airdamper tune --sim --firmware` and `--sim` with test_tune_sim's experiment (TUNE_ARGS) on the
  nominal rig: wall time, the identified natural frequency, the chosen pressure, the tuned peak measured
  against predicted (too long for a test: about 6 min at real-time factor 2).
"""

from __future__ import annotations

import contextlib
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

from bench import bench_sweep
from bench.bench_graph_cpu import cpu_s

UP_TIMEOUT_S = 240.0
CAM_SPEEDS_HZ = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
CAM_STEPS_HZ = ((2.231, 2.478), (2.478, 2.726), (4.461, 4.957))  # sweep steps: lambda 0.9->1.0->1.1, 1.8->2.0
CAM_STEADY_S = 3.0  # steady running measured per speed [s]
CAM_SETTLE_REL = 1e-3  # a step has settled when the period-mean speed stays within this of the target
PRESSURE_HOLD_S, PRESSURE_STEP_S = 20.0, 25.0
TUNE_ARGS = (  # test_tune_sim's experiment, on the nominal rig
    "--criterion", "hinf", "--identify-pa", "200000", "--lambda", "0.6,0.8,0.95,1.05,1.15,1.25,1.4,1.6,1.9",
    "--verify-points", "3", "--no-record", "--real-time-factor", "2",
)  # fmt: skip
ZETA_2_BAR, ZETA_2_41_BAR = 0.33, 0.30


def _domain() -> str:
    return str(random.SystemRandom().choice([*range(1, 102), *range(215, 233)]))


def _children(pid: int) -> list[int]:
    found: list[int] = []
    with contextlib.suppress(OSError):
        for task in Path(f"/proc/{pid}/task").iterdir():
            with contextlib.suppress(OSError):
                found += [int(c) for c in (task / "children").read_text().split()]
    return found


class Monitor:
    """/diagnostics of a running graph: sim_plant's achieved real-time factor and the board nodes' sequence
    gaps, in a background RosClient."""

    def __init__(self) -> None:
        self.rtf: list[float] = []
        self.gaps: dict[str, int] = {}
        self.truth: list[tuple[float, float]] = []  # (stamp, operating pressure [Pa])
        self._client: Any = None

    def __enter__(self) -> Monitor:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState

        from airdamper_rig.contract import GROUND_TRUTH_NAMES
        from airdamper_rig.rosclient import RosClient

        index = GROUND_TRUTH_NAMES.index("operating_pressure")

        def on_diagnostics(msg: Any) -> None:
            for status in msg.status:
                values = {kv.key: kv.value for kv in status.values}
                if status.name.endswith("sim_plant") and "achieved_real_time_factor" in values:
                    self.rtf.append(float(values["achieved_real_time_factor"]))
                if "sequence_gaps" in values:
                    self.gaps[status.name] = int(values["sequence_gaps"])

        def on_truth(msg: Any) -> None:
            self.truth.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, msg.position[index]))

        self._client = RosClient(f"bench_firmware_rig_{os.getpid()}").__enter__()
        self._client.subscribe("/diagnostics", DiagnosticArray, on_diagnostics)
        self._client.subscribe("/sim/ground_truth", JointState, on_truth)
        return self

    def set(self, node: str, values: dict[str, object]) -> None:
        reasons = self._client.set_parameters(node, values, timeout_s=60.0)
        if any(reasons):
            raise RuntimeError(f"{node} refused {values}: {reasons}")

    def __exit__(self, *exc: object) -> None:
        self._client.__exit__(*exc)


def _graph(run_dir: Path, firmware: bool, only: tuple[str, ...] = ()) -> Any:
    from airdamper_rig.bringup.graph import Graph

    graph = Graph(run_dir, sim=True, firmware=firmware, only=only)
    graph.start()
    graph.wait_until_up(UP_TIMEOUT_S)
    return graph


def _curve_rows(out: Path) -> list[dict[str, str]]:
    """A sweep's curve.csv rows in the order bench_sweep.summarise lists its errors (by window end)."""
    import csv

    with open(out / "curve.csv") as f:
        return sorted(csv.DictReader(f), key=lambda r: float(r["t_end_s"]))


def _cpu_cores(pids: dict[str, int], before: dict[str, float], wall_s: float) -> dict[str, float]:
    out = {}
    for name, pid in pids.items():
        with contextlib.suppress(OSError):
            out[name] = round((cpu_s(pid) - before[name]) / wall_s, 3)
    return out


def _graph_sweep(tmp: Path, firmware: bool) -> dict[str, Any]:
    """The default sweep on the all-firmware graph (or the emulators'), with its real-time factor, lost
    samples, cores and the machine's load average before and after."""
    from airdamper_rig.bringup.ament import resolve_executable

    os.environ.update(ROS_DOMAIN_ID=_domain(), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    name = "firmware" if firmware else "emulator"
    load_before = os.getloadavg()
    graph = _graph(tmp / f"{name}_graph", firmware=firmware)
    try:
        plant_pid = next(p.pid for p in graph.processes if p.name == "sim_plant")
        harnesses = {
            Path(Path(f"/proc/{c}/exe").resolve()).name + f"[{c}]": c for c in _children(plant_pid or 0)
        }
        nodes = {p.name: p.pid for p in graph.processes if p.pid is not None}
        pids = {**harnesses, **nodes}
        with Monitor() as monitor:
            airdamper = resolve_executable("airdamper")
            out = tmp / f"{name}_sweep"
            before = {n: cpu_s(p) for n, p in pids.items()}
            start = time.monotonic()
            proc = subprocess.run(
                [*airdamper.argv, "sweep", "--out", str(out), "--no-record"],
                env=airdamper.environment(), capture_output=True, text=True, timeout=3600,
            )  # fmt: skip
            wall_s = time.monotonic() - start
            cores = _cpu_cores(pids, before, wall_s)
            rtf, gaps = list(monitor.rtf), dict(monitor.gaps)
    finally:
        graph.stop()
    result = bench_sweep.summarise(out, proc.returncode, wall_s, proc.stderr)
    if "errors" in result:
        rel_stds = [float(r["mt1_std"]) / float(r["mt1"]) for r in _curve_rows(out)]
        result["z"] = [e / s for e, s in zip(result["errors"], rel_stds, strict=True)]
        result["max_abs_z"] = max(abs(z) for z in result["z"])
    harness_cores = sum(v for k, v in cores.items() if k in {*harnesses})
    result.update(
        rtf_min=round(min(rtf[2:]), 3) if len(rtf) > 2 else math.nan,
        rtf_median=round(float(np.median(rtf)), 3) if rtf else math.nan,
        sequence_gaps=gaps,
        cores=cores,
        harness_cores=round(harness_cores, 3),
        total_cores=round(sum(cores.values()), 3),
        load_average_before=[round(v, 2) for v in load_before],
        load_average_after=[round(v, 2) for v in os.getloadavg()],
    )
    return result


def _ramped_run(
    rig: Any, host: Any, speed: Any, target_hz: float, seconds: float
) -> list[tuple[float, float]]:
    """Drive the cam's setpoint as the cam_motor node does (CamSpeed at 20 Hz); the true (t, speed)."""
    from airdamper_rig.devices.protocol import SetSpeed

    truth: list[tuple[float, float]] = []
    for i in range(round(seconds / 0.01)):
        if i % 5 == 0:
            hz, _ = speed.update(target_hz, rig.t_s)
            host.send(SetSpeed(hz))
        truth += [(t.t_s, t.velocities[2]) for t in rig.step(0.01)]
        host.read()
    return truth


def _speed_error(t: np.ndarray, w: np.ndarray, hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(instantaneous, period-mean) relative error of the true cam speed ``w`` [rad/s] against ``hz``: the
    period mean (centred, one cam period) cancels the ripple at the cam frequency and its harmonics that
    the cam's load torque leaves, as the estimator's cam_track does."""
    from airdamper_rig.estimation.cam_track import centred_means

    relative = w / (2 * math.pi * hz) - 1.0
    return relative, centred_means(t, relative, 1.0 / hz)


def _settled_after(t: np.ndarray, error: np.ndarray, from_s: float, tolerance: float) -> float:
    """Seconds after ``from_s`` from which ``error`` stays within ``tolerance`` (NaN: never)."""
    off = np.flatnonzero(np.abs(error) > tolerance)
    if not off.size:
        return float(t[0] - from_s)
    return float(t[off[-1] + 1] - from_s) if off[-1] + 1 < t.size else math.nan


def _cam() -> dict[str, Any]:
    from airdamper_rig.control.cam import CamMotorConfig, CamSpeed
    from airdamper_rig.devices.protocol_client import ProtocolClient
    from airdamper_rig.sim.firmware_boards import open_sim_boards
    from airdamper_rig.sim.rig import SimConfig, SimRig

    steady: list[dict[str, float]] = []
    steps: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory(prefix="bench_cam_") as tmp:
        config = SimConfig(seed=6, ground_truth_rate_hz=500.0)
        rig = SimRig(config, open_sim_boards(config, Path(tmp), "cam_motor"))
        host = ProtocolClient(str(Path(tmp) / "cam_motor"))
        speed = CamSpeed(CamMotorConfig().ramp_hz_per_s)
        try:
            for hz in CAM_SPEEDS_HZ:
                _ramped_run(rig, host, speed, hz, 3.0)  # ramp and settle
                t, w = np.array(_ramped_run(rig, host, speed, hz, CAM_STEADY_S)).T
                error, period_mean = _speed_error(t, w, hz)
                inside = (t >= t[0] + 0.5 / hz) & (t <= t[-1] - 0.5 / hz)
                steady.append(
                    {
                        "hz": hz,
                        "rms": float(np.sqrt(np.mean(error**2))),
                        "mean": float(error.mean()),
                        "period_mean_max": float(np.max(np.abs(period_mean[inside]))),
                    }
                )
            for start_hz, end_hz in CAM_STEPS_HZ:
                _ramped_run(rig, host, speed, start_hz, 3.0)
                t0 = rig.t_s
                t, w = np.array(_ramped_run(rig, host, speed, end_hz, 2.0)).T
                ramp_end = t0 + abs(end_hz - start_hz) / speed.ramp.rate_per_s
                error, period_mean = _speed_error(t, w, end_hz)
                inside = t <= t[-1] - 0.5 / end_hz
                steps.append(
                    {
                        "from_hz": start_hz,
                        "to_hz": end_hz,
                        "settle_after_ramp_s": _settled_after(
                            t[inside], period_mean[inside], ramp_end, CAM_SETTLE_REL
                        ),
                        "peak_error": float(np.max(np.abs(error[t >= ramp_end]))),
                    }
                )
        finally:
            host.close()
            rig.close()
    return {"steady": steady, "steps": steps}


def _pressure_step(tmp: Path, firmware: bool) -> dict[str, Any]:
    """The host PID (pressure_controller) holding 2.0 bar, then stepping to 2.41 bar (sim_plant with only
    the pressure board as firmware, or all emulated)."""
    from airdamper_rig.model.damper import pressure_for_zeta_a
    from airdamper_rig.model.geometry import RigGeometry

    os.environ.update(ROS_DOMAIN_ID=_domain(), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    run_dir = tmp / f"pressure_{'firmware' if firmware else 'emulator'}"
    graph = _graph(run_dir, firmware=firmware, only=("sim_plant", "pressure_controller"))
    low = float(pressure_for_zeta_a(RigGeometry(), ZETA_2_BAR))
    high = float(pressure_for_zeta_a(RigGeometry(), ZETA_2_41_BAR))
    try:
        with Monitor() as monitor:
            monitor.set("/pressure_controller", {"target_zeta_a": ZETA_2_BAR})
            deadline = time.monotonic() + 120.0
            while not (monitor.truth and abs(monitor.truth[-1][1] / low - 1) < 0.005):
                if time.monotonic() > deadline:
                    raise RuntimeError("the tank never reached 2.0 bar")
                time.sleep(0.5)
            time.sleep(5.0)
            t_hold = monitor.truth[-1][0]
            time.sleep(PRESSURE_HOLD_S)
            monitor.set("/pressure_controller", {"target_zeta_a": ZETA_2_41_BAR})
            t_step = monitor.truth[-1][0]
            time.sleep(PRESSURE_STEP_S)
            truth = np.array(monitor.truth)
    finally:
        graph.stop()
    t, p = truth.T
    hold = p[(t >= t_hold) & (t < t_step)] / low - 1.0
    after = t >= t_step
    ts, ps = t[after] - t_step, p[after]
    outside = np.flatnonzero(np.abs(ps / high - 1.0) > 0.01)
    settle = float(ts[outside[-1] + 1]) if outside.size and outside[-1] + 1 < ts.size else math.nan
    return {
        "board": "firmware" if firmware else "emulator",
        "hold_max_error": float(np.max(np.abs(hold))),
        "hold_rms_error": float(np.sqrt(np.mean(hold**2))),
        "step_settle_1pct_s": settle,
        "step_overshoot_of_setpoint": float(max(0.0, ps.max() / high - 1.0)),
        "step_overshoot_of_step": float(max(0.0, (ps.max() - high) / (high - low))),
        "response": [
            (round(float(a), 2), round(float(b), 1)) for a, b in zip(ts[::25], ps[::25], strict=True)
        ],
    }


def _tune(tmp: Path, firmware: bool) -> dict[str, Any]:
    """`airdamper tune --sim [--firmware]` (TUNE_ARGS): its wall time and what tune.json says."""
    os.environ.update(ROS_DOMAIN_ID=_domain(), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    out = tmp / f"tune_{'firmware' if firmware else 'emulator'}"
    cmd = [str(Path(sys.executable).parent / "airdamper"), "tune", "--sim", *TUNE_ARGS, "--out", str(out)]
    start = time.monotonic()
    proc = subprocess.run(
        cmd + ["--firmware"] * firmware, capture_output=True, text=True, timeout=1800, env=dict(os.environ)
    )
    return {"board": "firmware" if firmware else "emulator", "exit_code": proc.returncode,
            **tune_summary(out), "wall_s": round(time.monotonic() - start, 1)}  # fmt: skip


def tune_summary(out: Path) -> dict[str, Any]:
    """The figures of a tune run folder's tune.json (empty without one)."""
    import json

    if not (out / "tune.json").is_file():
        return {}
    summary = json.loads((out / "tune.json").read_text())
    tuned = summary["tuned"]
    return {
        "pressure_pa": summary["pressure_pa"],
        "natural_frequency_hz": summary["identified"]["natural_frequency_hz"]["value"],
        "predicted_peak_mt1": tuned["predicted_peak"]["mt1"],
        "measured_peak_mt1": tuned["measured_peak"]["mt1"],
    }


def _tune_lines(results: list[dict[str, Any]]) -> list[str]:
    lines = [
        "| tune (test_tune_sim's experiment, nominal rig, RTF 2) | exit | wall [s] | f1 identified [Hz] | "
        "chosen pressure [Pa] | tuned peak measured / predicted |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        if "pressure_pa" not in r:
            lines.append(f"| {r['board']} | {r['exit_code']} | {r['wall_s']} | failed | | |")
            continue
        lines.append(
            f"| {r['board']} | {r['exit_code']} | {r['wall_s']} | {r['natural_frequency_hz']:.4f} | "
            f"{r['pressure_pa']:.6g} | {r['measured_peak_mt1']:.4f} / {r['predicted_peak_mt1']:.4f} |"
        )
    return lines


def _sweep_lines(fw: dict[str, Any], emu: dict[str, Any]) -> list[str]:
    if "points" not in fw or "points" not in emu:
        return [
            f"sweep failed: firmware {fw.get('error', '')[-300:]}; emulators {emu.get('error', '')[-300:]}"
        ]

    def row(name: str, r: dict[str, Any]) -> str:
        return (
            f"| {name} | {r['points']} | {100 * r['max_abs_error']:.3f} % | {r['max_abs_z']:.1f} | "
            f"{r['plant_time_s']:.1f} | {r['plant_time_s'] / emu['plant_time_s']:.3f} | "
            f"{r['rtf_median']} / {r['rtf_min']} | {sum(r['sequence_gaps'].values())} | "
            f"{r['harness_cores']} | {r['total_cores']} | {r['wall_time_s']} | "
            f"{' / '.join(f'{v:g}' for v in r['load_average_before'])} |"
        )

    return [
        "| default sweep (17 points) | points | max error vs physical theory (goal <= 0.2 %) | largest "
        "error / own std | plant time [s] | ratio to the emulators (goal <= 1.10) | real-time factor "
        "median / min (goal >= 1) | lost samples (goal 0) | harness cores (goal <= 1.0) | all cores | wall "
        "[s] | load average before (1/5/15 min) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
        row("all firmware", fw),
        row("emulators", emu),
        "",
        f"Cores per process during the firmware sweep: {fw['cores']}.",
    ]


def _cam_lines(cam: dict[str, Any], predicted_s: float) -> list[str]:
    steady = cam["steady"]
    steps = ", ".join(
        f"{s['from_hz']:g} -> {s['to_hz']:g} Hz: {1e3 * s['settle_after_ramp_s']:.0f} ms "
        f"(peak {100 * s['peak_error']:.1f} %)"
        for s in cam["steps"]
    )
    return [
        "| cam [Hz] | " + " | ".join(f"{r['hz']:g}" for r in steady) + " |",
        "|---|" + "---|" * len(steady),
        "| true speed error rms | " + " | ".join(f"{100 * r['rms']:.3f} %" for r in steady) + " |",
        "| largest period-mean error | "
        + " | ".join(f"{100 * r['period_mean_max']:.4f} %" for r in steady)
        + " |",
        "",
        f"Sweep steps, ramp end until the period-mean speed stays within 0.1 %: {steps}; the estimator's "
        f"predicted settle (median over the "
        f"firmware sweep's dwells): {predicted_s:.2f} s.",
    ]


def _pressure_lines(results: list[dict[str, Any]]) -> list[str]:
    lines = [
        "| pressure (host PID) | hold 2.0 bar: max error | rms | step to 2.41 bar: settle to 1 % [s] | "
        "overshoot of the setpoint | of the step |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        if "error" in r:
            lines.append(f"| {r['board']} | failed: {r['error'][:200]} | | | | |")
            continue
        lines.append(
            f"| {r['board']} | {100 * r['hold_max_error']:.2f} % | {100 * r['hold_rms_error']:.2f} % | "
            f"{r['step_settle_1pct_s']:.1f} | {100 * r['step_overshoot_of_setpoint']:.2f} % | "
            f"{100 * r['step_overshoot_of_step']:.1f} % |"
        )
    return lines


def _markdown(result: dict[str, Any]) -> str:
    fw = result["firmware_sweep"]
    lines = [
        "All-firmware rig (every board its AVR image under simavr, in lockstep) against the emulators.",
        "",
        *_sweep_lines(fw, result["emulator_sweep"]),
        "",
        *_cam_lines(result["cam"], fw.get("settle_predicted_median_s", math.nan)),
        "",
        *_pressure_lines(result["pressure"]),
        "",
        *_tune_lines(result.get("tune", [])),
    ]
    return "\n".join(lines) + "\n"


def run() -> dict[str, Any]:
    from airdamper_rig.devices import firmware

    firmware.build()
    result: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="bench_firmware_rig_") as tmp_name:
        tmp = Path(tmp_name)
        result["firmware_sweep"] = _graph_sweep(tmp, firmware=True)
        result["emulator_sweep"] = _graph_sweep(tmp, firmware=False)
        result["cam"] = _cam()
        result["pressure"] = []
        for fw in (True, False):
            try:
                result["pressure"].append(_pressure_step(tmp, fw))
            except (RuntimeError, TimeoutError) as exc:
                result["pressure"].append({"board": "firmware" if fw else "emulator", "error": str(exc)})
        result["tune"] = [_tune(tmp, firmware=fw) for fw in (True, False)]
    result["markdown"] = _markdown(result)
    return result


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2, default=str))
