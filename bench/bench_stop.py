"""The clean-stop test in every state, REPEATS times each (issue 26: 20), spread over its modes and signals.

Runs test/test_clean_stop.py (its every (mode, signal[, TLS side]) combination: ``AIRDAMPER_STOP_FULL=1``,
four per state, each ``AIRDAMPER_STOP_REPEATS`` = REPEATS / 4 times, rounded up) as a pytest subprocess and
counts, per state and per combination, the runs in which every node ended with exit code 0 and no abort,
traceback or fatal error in its log. Environment: BENCH_STOP_REPEATS (runs per state, default 20). Goal: 0
aborts and 0 non-zero exits in 20 repetitions of each state.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path
from typing import Any

REPEATS = int(os.environ.get("BENCH_STOP_REPEATS", "20"))
COMBINATIONS_PER_STATE = 4  # 2 modes x 2 signals; the TLS state: 2 sides x 2 signals (one mode)
PER_COMBINATION = -(-REPEATS // COMBINATIONS_PER_STATE)
REPO = Path(__file__).resolve().parents[1]
STATES = {
    "test_stop_while_starting": "while starting",
    "test_stop_while_a_board_is_missing": "while a board is missing",
    "test_stop_while_a_tls_peer_never_connected": "while a TLS peer never connected",
    "test_stop_mid_fill": "mid-fill",
    "test_stop_mid_sweep": "mid-sweep",
}


def run() -> dict[str, Any]:
    env = {**os.environ, "AIRDAMPER_STOP_FULL": "1", "AIRDAMPER_STOP_REPEATS": str(PER_COMBINATION)}
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="bench_stop_") as tmp:
        report = Path(tmp) / "junit.xml"
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "test/test_clean_stop.py",
             f"--junitxml={report}", "--timeout=600"],
            cwd=REPO, env=env, capture_output=True, text=True,
        )  # fmt: skip
        cases = list(ET.parse(report).getroot().iter("testcase")) if report.exists() else []
    runs: Counter[str] = Counter()
    clean: Counter[str] = Counter()
    state_runs: Counter[str] = Counter()
    state_clean: Counter[str] = Counter()
    failures: list[str] = []
    seen: Counter[str] = Counter()
    for case in reversed(cases):  # pytest-rerunfailures: each failed attempt is one more testcase, no failure
        name = case.get("name", "")
        seen[name] += 1
        rerun = seen[name] > 1  # an attempt before the last one of this test: it failed
        state = STATES.get(name.split("[", 1)[0], name)
        ids = re.search(r"\[(.*)\]", name)
        parts = ids.group(1).split("-") if ids else []  # mode, signal, repeat[, side]
        key = f"{state} ({'-'.join(p for i, p in enumerate(parts) if i != 2)})"
        runs[key] += 1
        state_runs[state] += 1
        problem = case.find("failure")
        problem = problem if problem is not None else case.find("error")
        if rerun:
            failures.append(f"{name}: failed and was rerun (conftest's flaky marker; see pytest_tail)")
        elif problem is not None:
            message = problem.get("message", "")
            failures.append(f"{name}: {message.splitlines()[0][:300] if message else ''}")
        else:
            clean[key] += 1
            state_clean[state] += 1
    rows = ["| state | runs | clean (exit 0, no abort) |", "|---|---:|---:|"]
    rows += [f"| {state} | {state_runs[state]} | {state_clean[state]} |" for state in STATES.values()]
    rows += ["", "| state (mode-signal[-side]) | runs | clean |", "|---|---:|---:|"]
    rows += [f"| {key} | {runs[key]} | {clean[key]} |" for key in sorted(runs)]
    load = os.getloadavg()
    markdown = "\n".join(rows) + (
        f"\n\n{sum(runs.values())} runs, {sum(clean.values())} clean, in {time.monotonic() - started:.0f} s "
        f"(pytest exit {proc.returncode}; `make bench ARGS=stop`, {PER_COMBINATION} runs of each "
        f"combination). Goal: 0 aborts and 0 non-zero exits in {REPEATS} repetitions of each state. "
        f"Load average at the end {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} on {os.cpu_count()} cores.\n"
        + ("".join(f"\n- {f}" for f in failures[:20]) + "\n" if failures else "")
    )
    return {
        "repeats_per_state": REPEATS,
        "repeats_per_combination": PER_COMBINATION,
        "state_runs": dict(state_runs),
        "state_clean": dict(state_clean),
        "runs": dict(runs),
        "clean": dict(clean),
        "failures": failures,
        "pytest_exit": proc.returncode,
        "pytest_tail": proc.stdout[-3000:],
        "markdown": markdown,
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2, default=str))
