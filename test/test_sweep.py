"""The main job end to end: the whole graph against the simulated plant, a short sweep, the curve.

Issue 5's acceptance: `airdamper sweep --sim --lambda 0.8,1.0,1.15,1.4 --zeta-a 0.30 --out DIR` lands within
1% of the physical three-element theory at every point, at the operating point each row reports; issue 9's
dwells.csv accounts for every dwell; issue 27's sweep after the pressure change measures as soon as the
pressure has landed (the tank gas still warm), and timing.json says what the way to the first point cost.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import SIM_REAL_TIME_FACTOR

from airdamper_rig.estimation.dwell import read_dwells_csv
from airdamper_rig.estimation.sweep_plan import physical_mt1
from airdamper_rig.model.geometry import RigGeometry

VENV_BIN = Path(sys.executable).parent


def test_the_sweep_sees_a_latched_pressure_fault_on_diagnostics_and_its_clearing() -> None:
    """A latched fault never settles: the sweep stops on it with the controller's reason (it once waited its
    whole settle timeout, then said only that the pressure did not settle)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from airdamper_rig.experiment.observer import SweepObserver

    def status(name: str, state: str, message: str) -> DiagnosticArray:
        values = [KeyValue(key="state", value=state)]
        return DiagnosticArray(status=[DiagnosticStatus(name=name, message=message, values=values)])

    observer = SweepObserver()
    observer.on_diagnostics(status("/rig/pressure_controller", "fault", "pressure fault: frozen"))
    assert observer.pressure_fault == "pressure fault: frozen"
    observer.on_diagnostics(status("/rig/lvdt_base", "fault", "not ours"))
    assert observer.pressure_fault == "pressure fault: frozen"
    observer.on_diagnostics(status("/rig/pressure_controller", "control", "streaming"))
    assert observer.pressure_fault == ""


def test_sweep_refuses_bad_arguments_without_traceback(tmp_path: Path) -> None:
    proc = subprocess.run(
        [str(VENV_BIN / "airdamper"), "sweep", "--lambda", "x", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "--lambda" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "args, says",
    [
        (["--max-error", "nan"], "--max-error"),
        (["--max-error", "2"], "--max-error"),
        (["--max-error", "1e-3", "--target-rel-std", "3e-4"], "not allowed with"),
    ],
)
def test_sweep_refuses_a_bad_error_bound(tmp_path: Path, args: list[str], says: str) -> None:
    proc = subprocess.run(
        [str(VENV_BIN / "airdamper"), "sweep", *args, "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert says in proc.stderr and "Traceback" not in proc.stderr


class _ClientLosingRequests:
    """A parameter client whose first ``lost`` requests go to a process that died with them in flight."""

    def __init__(self, lost: int) -> None:
        self.lost, self.calls = lost, []

    def set_parameters(self, node: str, values: dict, timeout_s: float) -> list[str]:
        self.calls.append((node, dict(values), timeout_s))
        if len(self.calls) <= self.lost:
            raise TimeoutError("no answer from the graph in time")
        return [""]


def test_a_frequency_request_lost_with_a_dying_cam_node_is_sent_again(tmp_path: Path) -> None:
    from airdamper_rig.experiment.sweep import Sweep, SweepSettings

    sweep = Sweep(SweepSettings(), [1.0], tmp_path)
    client = _ClientLosingRequests(lost=2)
    sweep._command_frequency(client, 2.5)
    assert [c[:2] for c in client.calls] == [("/cam_motor", {"excitation_hz": 2.5})] * 3
    assert all(c[2] <= 5.0 for c in client.calls)  # each try short: the restart is seen between tries


def test_a_frequency_request_unanswered_for_its_whole_budget_gives_up(tmp_path: Path) -> None:
    from airdamper_rig.experiment.sweep import Sweep, SweepSettings

    sweep = Sweep(SweepSettings(), [1.0], tmp_path)
    with pytest.raises(TimeoutError):
        never_answers = _ClientLosingRequests(lost=10**6)
        sweep._set_retrying(never_answers, "/cam_motor", "excitation_hz", 2.5, "", total_s=0.0)


@pytest.mark.integration
@pytest.mark.graph
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sim_sweep_within_one_percent_of_physical_theory(ros_domain: int, tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            str(VENV_BIN / "airdamper"),
            "sweep",
            "--sim",
            "--lambda",
            "0.8,1.0,1.15,1.4",
            "--zeta-a",
            "0.30",
            "--real-time-factor",
            str(SIM_REAL_TIME_FACTOR),  # not a timing test: timing.json is in plant time
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=840,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    for name in ["curve.csv", "dwells.csv", "curve.png", "params.yaml", "timing.json"]:
        assert (out / name).is_file(), name
    assert (out / "bag" / "metadata.yaml").is_file()
    check_curve(out / "curve.csv", points=4, zeta_a=0.30, rel=0.01)
    # every dwell is accounted for: one per commanded lambda, each with its point
    dwells = read_dwells_csv(out / "dwells.csv")
    for lam in (0.8, 1.0, 1.15, 1.4):
        (d,) = [d for d in dwells if abs(d.lambda_ / lam - 1.0) < 0.02]
        assert d.point and d.reason == "point converged", d
        assert d.time_to_point_s < 2.0 * d.physical_limit_s, d  # the policy, not a fixed cycle count
    assert "landed" in proc.stderr and "tank gas" not in proc.stderr  # 0.33 -> 0.30: no thermal wait
    timing = json.loads((out / "timing.json").read_text())
    assert math.isfinite(timing["first_point_s"]) and timing["first_point_s"] <= 30.0, timing  # plant s


def check_curve(curve_csv: Path, points: int, zeta_a: float, rel: float) -> None:
    """Every row at the commanded zeta_a (3 %) and within ``rel`` of the physical three-element theory at
    the operating point (k, zeta_a, pressure: the tank gas possibly warm) the row reports."""
    with open(curve_csv) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == points
    geom = RigGeometry()
    for row in rows:
        assert float(row["zeta_a"]) == pytest.approx(zeta_a, rel=0.03)
        theory = physical_mt1(
            {name: float(row[name]) for name in ("lambda", "k", "zeta_a", "pressure_pa")}, geom
        )
        assert float(row["mt1"]) == pytest.approx(theory, rel=rel), row


def _node_pid(executable: str, run_dir: Path) -> int | None:
    """PID of the graph process running ``executable`` with params files under ``run_dir``."""
    for proc in Path("/proc").iterdir():
        try:
            argv = (proc / "cmdline").read_bytes().decode().split("\0")
        except (OSError, ValueError):
            continue
        if any(a.endswith(f"/{executable}") for a in argv) and any(str(run_dir) in a for a in argv):
            return int(proc.name)
    return None


@pytest.mark.integration
@pytest.mark.graph
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_node_killed_mid_point_gets_that_point_measured_again(ros_domain: int, tmp_path: Path) -> None:
    out = tmp_path / "run"
    # twice real time, not SIM_REAL_TIME_FACTOR: the kill must land inside the first point (about 4 s of
    # plant time), after the test has seen the point start and found the node's pid on a loaded machine
    cmd = [str(VENV_BIN / "airdamper"), "sweep", "--sim", "--lambda", "0.9,1.2", "--zeta-a", "0.33"]
    cmd += ["--real-time-factor", "2"]
    proc = subprocess.Popen(
        [*cmd, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True)
    reader.start()
    deadline = time.monotonic() + 600
    while not any("lambda 0.900 (" in line for line in lines) and time.monotonic() < deadline:
        assert proc.poll() is None, "".join(lines)[-3000:]
        time.sleep(0.05)
    pid = _node_pid("cam_motor", out)
    assert pid is not None, "".join(lines)[-3000:]
    os.kill(pid, signal.SIGKILL)  # mid-point: the cam coasts down while the graph restarts the node
    proc.wait(timeout=600)
    reader.join(10)  # the reader owns stderr (communicate() would race it for the pipe)
    stdout, stderr = proc.stdout.read(), "".join(lines)
    assert proc.returncode == 0, stdout[-2000:] + stderr[-4000:]
    assert "cam_motor restarted at 2.231 Hz" in stderr, stderr[-4000:]
    assert "each of those points was measured again" in stderr
    check_curve(out / "curve.csv", points=2, zeta_a=0.33, rel=0.01)


def test_hardware_no_damper_sweep_needs_the_operator_or_yes() -> None:
    import io

    from airdamper_rig.experiment.operator import confirm_damper

    confirm_damper(False, assume_yes=True)  # --yes: the operator did it beforehand
    with pytest.raises(ValueError, match=r"unhooked from the sprung mass.*--yes"):
        confirm_damper(False, assume_yes=False, stream=io.StringIO("\n"))  # no terminal to ask on

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    confirm_damper(False, assume_yes=False, stream=Terminal("\n"))  # Enter: confirmed
    with pytest.raises(ValueError, match="hooked to the sprung mass: no confirmation"):
        confirm_damper(True, assume_yes=False, stream=Terminal(""))  # end of input
