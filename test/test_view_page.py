"""`airdamper view` in headless Chromium (Debian's chromium) during a short `airdamper sweep --sim`.

The page connects over its WebSocket, draws LVDT and pressure samples, the theory at the measured operating
point and the curve point by point (read from the DOM state the page keeps of what it drew), reports a refused
target_zeta_a and an accepted one, and ends with the same points as the sweep's curve.csv.
"""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from airdamper_rig.view import free_local_port
from airdamper_rig.view.browser import HeadlessChromium

pytestmark = [pytest.mark.integration, pytest.mark.graph, pytest.mark.slow]
VENV_BIN = Path(sys.executable).parent
LAMBDAS = "0.9,1.1"
# the graph's own target (config/rig.yaml, the sim's initial 2 bar): no pressure change, so no thermal wait
# for the tank gas (105 s of plant at 0.30); the pressure change and its wait are test_sweep's
ZETA_A = "0.33"


def _stop(proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def _dataset(browser: HeadlessChromium) -> dict[str, str]:
    return browser.evaluate("Object.assign({}, document.body.dataset)")


@pytest.mark.timeout(900)
def test_live_page_follows_a_sim_sweep(ros_domain: int, tmp_path: Path) -> None:
    port = free_local_port()
    out = tmp_path / "sweep"
    with open(tmp_path / "sweep.log", "wb") as sweep_log, open(tmp_path / "view.log", "wb") as view_log:
        sweep = subprocess.Popen(
            [str(VENV_BIN / "airdamper"), "sweep", "--sim", "--lambda", LAMBDAS, "--zeta-a", ZETA_A, "--out",
             str(out), "--no-record"],
            stdout=sweep_log, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
        view = subprocess.Popen(
            [str(VENV_BIN / "airdamper"), "view", "--port", str(port)],
            stdout=view_log, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
    try:
        with HeadlessChromium() as browser:
            browser.open(f"http://127.0.0.1:{port}/")
            browser.wait_for("document.body.dataset.connected === '1'", 60)
            browser.wait_for("Number(document.body.dataset.lvdtSamples) > 200", 240)
            browser.wait_for("Number(document.body.dataset.pressureSamples) > 50", 60)
            browser.wait_for("document.body.dataset.theory === '1'", 120)
            browser.wait_for("Number(document.body.dataset.diagnostics) >= 6", 60)

            def set_zeta(value: str) -> str:
                browser.evaluate(
                    "document.body.dataset.lastSet = '';"
                    f"document.getElementById('zeta-input').value = '{value}';"
                    "document.getElementById('zeta-set').click(); true"
                )
                browser.wait_for("document.body.dataset.lastSet !== ''", 60)
                return browser.evaluate("document.getElementById('zeta-result').textContent")

            refused = set_zeta("0.1")
            assert _dataset(browser)["lastSet"] == "refused" and "reachable zeta_a" in refused, refused
            accepted = set_zeta(ZETA_A)  # the sweep's own target: accepted, changes nothing
            assert _dataset(browser)["lastSet"] == "accepted" and ZETA_A in accepted, accepted

            browser.wait_for("Number(document.body.dataset.curvePoints) >= 1", 400)
            assert browser.evaluate("document.getElementById('mt1').dataset.drawn") == "1"
            browser.wait_for("Number(document.body.dataset.curvePoints) >= 2", 400)
            points = json.loads(browser.evaluate("JSON.stringify(state.curve.points)"))
            theory = json.loads(browser.evaluate("JSON.stringify(state.curve.theory)"))
            assert theory["source"] == "measured points" and len(theory["lambda"]) == len(theory["physical"])
            assert all(p["mt1_low"] < p["mt1"] < p["mt1_high"] for p in points)
            shot = browser.screenshot(tmp_path / "view.png")
            assert shot.stat().st_size > 20_000
        assert sweep.wait(400) == 0, (tmp_path / "sweep.log").read_text()[-4000:]
    finally:
        _stop(view)
        _stop(sweep, 120)
    with open(out / "curve.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(LAMBDAS.split(","))
    for r in rows:  # every point of the sweep's curve.csv (10 digits) was on the page, which may show more:
        # the estimator's curve also holds the points of interrupted dwells
        lam, mt1 = float(r["lambda"]), float(r["mt1"])
        assert any(p["lambda"] == pytest.approx(lam, rel=1e-9) and p["mt1"] == pytest.approx(mt1, rel=1e-9)
                   for p in points), (r, points)  # fmt: skip
