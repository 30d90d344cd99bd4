"""Issue 31 item 4: frf.uff (UFF 58b) and frf.csv beside curve.csv; the UFF round-trips through pyuff and
loads in SDyPy's EMA tools and in a reader written from the format's record layout; damaged files give one
line naming the file."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import pyuff
from sdypy import EMA

from airdamper_rig.estimation.frf_files import (
    COMPANIONS,
    FRF_CSV_COLUMNS,
    read_frf_uff,
    run_id_lines,
    write_frf_csv,
    write_frf_uff,
)
from airdamper_rig.model.geometry import RigGeometry


def measured_rows(rng: np.random.Generator, n: int) -> list[dict[str, float]]:
    """Rows as a sweep writes them, drawn wide: uneven frequencies over 0.2-12 Hz, any magnitude and phase,
    values with full double precision (no round numbers a lossy format could keep)."""
    f = np.sort(rng.uniform(0.2, 12.0, n))
    return [
        {
            "frequency_hz": float(fi),
            "lambda": float(fi / 2.478),
            "mt1": float(rng.uniform(0.05, 5.0)),
            "phase_deg": float(rng.uniform(-179.9, 179.9)),
            "mt1_std": float(rng.uniform(1e-5, 1e-2)),
            "phase_std_deg": float(rng.uniform(1e-3, 1.0)),
            "pressure_pa": float(rng.uniform(1.0e5, 6.0e5)),
            "frequency_std_hz": float(rng.uniform(0.0, 1e-3)),
        }
        for fi in f
    ]


def expected_frf(rows: list[dict[str, float]]) -> np.ndarray:
    return np.array([r["mt1"] * np.exp(1j * math.radians(r["phase_deg"])) for r in rows])


@pytest.mark.parametrize("seed", range(5))
def test_uff_round_trips_through_pyuff_values_to_1e_12_frequencies_exact(tmp_path: Path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    rows = measured_rows(rng, int(rng.integers(2, 40)))
    path = tmp_path / "frf.uff"
    write_frf_uff(rows, path, ["X1/U test " + "x" * 100, "rig", "run"])  # an over-long ID line is cut
    sets = pyuff.UFF(str(path)).read_sets()
    frf = sets[0]
    assert frf["type"] == 58 and frf["func_type"] == 4
    assert np.array_equal(frf["x"], [r["frequency_hz"] for r in rows])
    assert np.max(np.abs(frf["data"] / expected_frf(rows) - 1.0)) < 1e-12
    assert (frf["rsp_node"], frf["rsp_dir"], frf["ref_node"], frf["ref_dir"]) == (2, 3, 1, 3)
    assert frf["abscissa_spec_data_type"] == 18 and frf["ordinate_spec_data_type"] == 8
    assert frf["orddenom_spec_data_type"] == 8 and frf["abscissa_axis_units_lab"].strip() == "Hz"
    assert len(frf["id1"].rstrip()) == 80
    companions = {s["id1"].strip(): s for s in sets[1:]}
    assert sorted(companions) == sorted(f"airdamper_rig: {c}" for c in COMPANIONS)
    for name in COMPANIONS:
        values = companions[f"airdamper_rig: {name}"]["data"]
        assert np.array_equal(values, [r[name] for r in rows])  # binary: bit-exact


def test_our_reader_gives_back_the_rows(tmp_path: Path) -> None:
    rows = measured_rows(np.random.default_rng(7), 17)
    write_frf_uff(rows, tmp_path / "frf.uff", ["X1/U a sweep"])
    (read,) = read_frf_uff(tmp_path / "frf.uff")
    assert read.label == "X1/U a sweep" and sorted(read.companions) == sorted(COMPANIONS)
    for got, want in zip(read.rows, rows, strict=True):
        assert got["frequency_hz"] == want["frequency_hz"]
        assert got["mt1"] == pytest.approx(want["mt1"], rel=1e-13)
        assert got["phase_deg"] == pytest.approx(want["phase_deg"], abs=1e-11)
        for name in COMPANIONS:
            assert got[name] == want[name]


def test_sdypy_ema_loads_the_frf(tmp_path: Path) -> None:
    rows = measured_rows(np.random.default_rng(3), 17)
    write_frf_uff(rows, tmp_path / "frf.uff", ["X1/U"])
    model = EMA.Model(lower=0.0, upper=rows[-1]["frequency_hz"], pol_order_high=10)
    model.read_uff(str(tmp_path / "frf.uff"))
    kept = model.frf.shape[1]  # EMA drops the bin at its upper limit (here: the last one)
    assert model.frf.shape == (1, kept) and kept >= 16
    assert np.max(np.abs(model.frf[0] / expected_frf(rows)[:kept] - 1.0)) < 1e-12
    assert np.array_equal(model.freq, [r["frequency_hz"] for r in rows][:kept])
    assert model.frf_form == "receptance"  # displacement over displacement


def read_58b_by_the_format(data: bytes) -> list[dict[str, Any]]:
    """A reader written from the I-DEAS dataset 58 / 58b record layout, not from pyuff: each dataset is
    "    -1", the 58b line (I6,1A1,I6,I6,I12,I12,...: byte order, float format, ASCII lines, bytes), that many
    ASCII records, exactly that many bytes of data, "    -1". It skips the binary block by the byte count,
    as analysers do, so a wrong count misreads the rest of the file."""
    sets, pos = [], 0
    while pos < len(data):
        assert data[pos : pos + 7] == b"    -1\n", f"no delimiter at byte {pos}"
        end = data.index(b"\n", pos + 7)
        line = data[pos + 7 : end].decode("ascii")
        assert line[:6] == "    58" and line[6] == "b"
        order, fp_format = int(line[7:13]), int(line[13:19])
        n_lines, n_bytes = int(line[19:31]), int(line[31:43])
        assert fp_format == 2 and n_lines == 11  # IEEE 754
        records = []
        for _ in range(n_lines):
            start, end = end + 1, data.index(b"\n", end + 1)
            records.append(data[start:end].decode("ascii"))
        block = data[end + 1 : end + 1 + n_bytes]
        pos = end + 1 + n_bytes
        assert data[pos : pos + 7] == b"    -1\n", "the binary block is not the header's byte count long"
        pos += 7
        # record 6: 2(I5,I10),2(1X,10A1,I10,I4); record 7: 3I10,3E13.5; records 8-9: I10,3I5,2(1X,20A1)
        function_type = int(records[5][0:5])
        rsp_node, rsp_dir = int(records[5][41:51]), int(records[5][51:55])
        ref_node, ref_dir = int(records[5][66:76]), int(records[5][76:80])
        ordinate_type, n_points, even = int(records[6][0:10]), int(records[6][10:20]), int(records[6][20:30])
        assert even == 0 and ordinate_type in (4, 6)  # uneven abscissa; real or complex double
        values = np.frombuffer(block, dtype="<f8" if order == 1 else ">f8").reshape(n_points, -1)
        frf = values[:, 1] + 1j * values[:, 2] if ordinate_type == 6 else values[:, 1]
        sets.append(
            {
                "id1": records[0].strip(),
                "function_type": function_type,
                "response": (rsp_node, rsp_dir),
                "reference": (ref_node, ref_dir),
                "abscissa_type": int(records[7][0:10]),
                "abscissa_units": records[7][47:67].strip(),
                "ordinate_type": int(records[8][0:10]),
                "x": values[:, 0],
                "data": frf,
            }
        )
    return sets


def test_a_reader_that_follows_the_format_byte_counts_reads_every_dataset(tmp_path: Path) -> None:
    rows = measured_rows(np.random.default_rng(11), 17)
    write_frf_uff(rows, tmp_path / "frf.uff", ["X1/U by the format"])
    frf, *companions = read_58b_by_the_format((tmp_path / "frf.uff").read_bytes())
    assert (frf["function_type"], frf["response"], frf["reference"]) == (4, (2, 3), (1, 3))
    assert (frf["abscissa_type"], frf["abscissa_units"], frf["ordinate_type"]) == (18, "Hz", 8)
    assert np.array_equal(frf["x"], [r["frequency_hz"] for r in rows])
    assert np.max(np.abs(frf["data"] / expected_frf(rows) - 1.0)) < 1e-12
    assert [c["id1"] for c in companions] == [f"airdamper_rig: {c}" for c in COMPANIONS]
    for name, companion in zip(COMPANIONS, companions, strict=True):
        assert companion["function_type"] == 0 and np.array_equal(companion["data"], [r[name] for r in rows])


def test_frf_csv_has_real_and_imaginary_parts(tmp_path: Path) -> None:
    rows = measured_rows(np.random.default_rng(5), 6)
    write_frf_csv(list(reversed(rows)), tmp_path / "frf.csv")
    with (tmp_path / "frf.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert list(table[0]) == list(FRF_CSV_COLUMNS)
    for got, want, h in zip(table, rows, expected_frf(rows), strict=True):  # sorted by frequency
        assert float(got["frequency_hz"]) == pytest.approx(want["frequency_hz"], rel=1e-9)
        assert complex(float(got["frf_real"]), float(got["frf_imag"])) == pytest.approx(h, rel=1e-9)


def test_id_lines_describe_the_rig_and_the_run_within_80_characters() -> None:
    rows = [{"pressure_pa": 2.0e5, "k": 0.3985, "zeta_a": 0.3292}] * 3
    lines = run_id_lines("sweep at target zeta_a = 0.33", RigGeometry(), rows, "sweep-20261214-234118")
    assert len(lines) == 4 and all(len(line) <= 80 for line in lines)
    assert "k1 970 N/m" in lines[1] and "l_pipe 3 m" in lines[2] and "k 0.3985" in lines[3]
    assert "sweep-20261214-234118" in lines[3]
    detached = run_id_lines("no damper", RigGeometry(), [{"pressure_pa": 2e5, "k": 0.0, "zeta_a": 0.0}], "r")
    assert "damper detached" in detached[3]


@pytest.mark.parametrize(
    ("content", "why"),
    [
        (b"", "no frequency response function"),
        (b"    -1\n    58\ngarbage\n    -1\n", "not a readable UFF file|no frequency response"),
        (b"\x00\xff" * 300, "not a readable UFF file|no frequency response"),
    ],
)
def test_damaged_or_foreign_files_are_one_line_errors_naming_the_file(
    tmp_path: Path, content: bytes, why: str
) -> None:
    path = tmp_path / "bad.uff"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=why) as info:
        read_frf_uff(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_a_truncated_file_is_an_error_and_a_failed_write_leaves_no_file(tmp_path: Path) -> None:
    rows = measured_rows(np.random.default_rng(1), 9)
    write_frf_uff(rows, tmp_path / "frf.uff", ["X1/U"])
    data = (tmp_path / "frf.uff").read_bytes()
    for fraction in (0.1, 0.3, 0.5, 0.9):  # inside the FRF, after it, between and inside the companions
        (tmp_path / "cut.uff").write_bytes(data[: round(len(data) * fraction)])
        with pytest.raises(ValueError, match=r"cut\.uff: (cut short|no frequency response)"):
            read_frf_uff(tmp_path / "cut.uff")
    with pytest.raises(ValueError, match="at least two points"):
        write_frf_uff(rows[:1], tmp_path / "one.uff", [])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.uff", "frf.uff"]
