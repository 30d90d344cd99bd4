"""`airdamper bag replay` on rosbag2 bags written by another tool, of a cam this project did not model.

The bags come from :mod:`foreign_rig` (numpy, scipy and rosbags only: no code of airdamper_rig) through
rosbags' own writer, as issue 25's bags did: 1 kHz LVDTs with noise, quantisation, sample-time jitter, a
slow drift and a short dropout; a /cam/joint_state at 50 Hz whose speed carries white noise per message;
/damper/pressure; and a cam that moves between steps by a linear 0.5-s ramp (a drive's ramp generator,
not the first-order approach of the sim's motor). Every dwell of 5 s or more must give a point within
0.5 % of the plant's X1/U and 1 degree of its phase.
"""

from __future__ import annotations

import csv
import math
import subprocess
from pathlib import Path

import foreign_rig as fr
import numpy as np
import pytest
from conftest import VENV_BIN

NINE_S = [1.6, 2.033, 2.467, 2.9, 3.333, 3.767, 4.2]  # the 9-s dwells of the first bag
FIVE_S = [2.0, 2.4, 2.8, 3.2, 3.6, 4.0, 4.4]  # ... and the 5-s dwells of its second


def _ramped_record(
    seed: int, frequencies: list[float], dwell_s: float, cam: fr.CamSignal, ramp_s: float = 0.5
) -> fr.Record:
    rng = np.random.default_rng(seed)
    dwells = [
        fr.Dwell(f, i * dwell_s, dwell_s, fr.Approach("ramp", duration_s=ramp_s))
        for i, f in enumerate(frequencies)
    ]

    def lvdt(clock_ppm: float, dropouts: tuple[tuple[float, float], ...] = ()) -> fr.LvdtSignal:
        return fr.LvdtSignal(
            rate_hz=1000.0,
            noise_m=7e-6,
            clock_ppm=clock_ppm,
            clock_offset_s=float(rng.uniform(-3e-5, 3e-5)),
            jitter_s=1e-5,
            dropouts=dropouts,
            drift_m_s=float(rng.uniform(-1e-5, 1e-5)),
        )

    drop = ((float(rng.uniform(5.0, 6.0 * dwell_s)), 0.15),)
    base, sprung = lvdt(float(rng.uniform(-2, 2))), lvdt(float(rng.uniform(-2, 2)), drop)
    return fr.simulate(
        fr.Rig.at_pressure(2.0e5), 2.0e5, dwells, cam, base, sprung, rng, start_hz=frequencies[0]
    )


def _replay(bag: Path, out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    argv = [str(VENV_BIN / "airdamper"), "bag", "replay", str(bag), "--out", str(out), *extra]
    return subprocess.run(argv, capture_output=True, text=True, timeout=300)


CASES = {
    "9-s dwells, sqlite3": (NINE_S, 9.0, "sqlite3", fr.CamSignal(noise_rel=2e-4, jitter_s=5e-4)),
    "5-s dwells, mcap": (FIVE_S, 5.0, "mcap", fr.CamSignal(noise_rel=2e-4, jitter_s=5e-4)),
    "5-s dwells, noisier counts and ripple, mcap": (
        FIVE_S,
        5.0,
        "mcap",
        fr.CamSignal(
            ripple_1=0.004, ripple_2=0.002, noise_rel=2e-3, counts_per_rev=4096, speed_window_s=0.05
        ),
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_every_dwell_of_a_bag_whose_cam_ramps_gives_its_point(case: str, tmp_path: Path) -> None:
    frequencies, dwell_s, storage, cam = CASES[case]
    record = _ramped_record(list(CASES).index(case) + 11, frequencies, dwell_s, cam)
    bag = tmp_path / "bag"
    fr.write_bag(record, bag, storage)
    done = _replay(bag, tmp_path / "out", "--require-points")
    assert done.returncode == 0, done.stdout + done.stderr
    with open(tmp_path / "out" / "curve.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(frequencies), done.stdout
    for row, f in zip(rows, frequencies, strict=True):
        truth = complex(record.rig.response(float(row["frequency_hz"])))
        assert abs(float(row["frequency_hz"]) - f) < 5.0 * float(row["frequency_std_hz"]), row
        assert abs(float(row["mt1"]) / abs(truth) - 1.0) < 5e-3, (row, abs(truth))
        assert abs(float(row["phase_deg"]) - math.degrees(np.angle(truth))) < 1.0, (
            row,
            np.angle(truth, True),
        )
        assert float(row["converged"]) == 1.0, row


def test_a_bag_without_any_point_says_so_and_fails_with_require_points(tmp_path: Path) -> None:
    """1.2-s dwells after 0.5-s ramps hold no minimum window (2.6 cycles: 1.0-1.3 s): the summary says so
    loudly, on stderr, and ``--require-points`` turns it into exit 1 for scripts; without it the replay
    still exits 0."""
    record = _ramped_record(5, [2.0, 2.3, 2.6], 1.2, fr.CamSignal(noise_rel=2e-4))
    bag = tmp_path / "bag"
    fr.write_bag(record, bag, "mcap")
    strict = _replay(bag, tmp_path / "strict", "--require-points")
    assert strict.returncode == 1, strict.stdout + strict.stderr
    assert "NO POINT: none of the 3 dwell(s) gave a transmissibility point" in strict.stderr
    assert "too short" in strict.stdout
    lenient = _replay(bag, tmp_path / "lenient")
    assert lenient.returncode == 0 and "NO POINT" in lenient.stderr
