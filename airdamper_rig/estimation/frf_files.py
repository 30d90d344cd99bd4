"""The measured FRF in the vibration field's exchange formats, beside curve.csv: frf.csv (real and imaginary
parts) and frf.uff (Universal File Format dataset 58, which ME'scope, Simcenter, pyuff, SDyPy and pyFRF read).

frf.uff holds, per curve, one dataset 58 of function type 4 (frequency response function): H = X1/U,
complex, at the measured frequencies (uneven abscissa, Hz); response node 2 (the sprung mass, +Z),
reference node 1 (the base, +Z); ordinate and denominator both displacement in m, so H is the dimensionless
motion transmissibility. Its ID lines 1-4 describe the rig and the run; line 5 counts the companions that
follow: datasets 58 of function type 0 (general) on the same abscissa with what identification needs and an
analyser's FRF usually lacks (``COMPANIONS``), each named on its ID line 1 (``airdamper_rig: mt1_std`` ...).
Tools that look for FRFs (function type 4) skip them.

The file is binary 58 ("58b"): every double round-trips exactly (ASCII 58 keeps 6 digits of frequency).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from airdamper_rig.estimation.curve import TransmissibilityPoint, write_table_csv
from airdamper_rig.model.geometry import RigGeometry

FRF_CSV_COLUMNS = (
    "frequency_hz",
    "lambda",
    "frf_real",
    "frf_imag",
    "mt1",
    "phase_deg",
    "mt1_std",
    "phase_std_deg",
)
"""frf.csv: H = X1/U = frf_real + j frf_imag (phase of the sprung mass relative to the base)."""
COMPANIONS = ("mt1_std", "phase_std_deg", "pressure_pa", "frequency_std_hz")
"""curve.csv columns that frf.uff carries beside the FRF, as function-type-0 datasets."""
COMPANION_TAG = "airdamper_rig: "
COUNT_NOTE = "airdamper_rig companion datasets follow (stds, operating pressure)"
FRF_FUNCTION_TYPE = 4
GENERAL_FUNCTION_TYPE = 0
FREQUENCY_DATA_TYPE = 18  # UFF 58 specific data types: abscissa frequency, ordinate displacement
DISPLACEMENT_DATA_TYPE = 8
RESPONSE = ("sprung", 2, 3)  # entity name, node, direction (+Z)
REFERENCE = ("base", 1, 3)
ID_LINE_CHARS = 80


def _rows(points: Sequence[TransmissibilityPoint | Mapping[str, float]]) -> list[Mapping[str, float]]:
    rows = [p.as_row() if isinstance(p, TransmissibilityPoint) else p for p in points]
    return sorted(rows, key=lambda r: float(r["frequency_hz"]))


def complex_frf(rows: Sequence[Mapping[str, float]]) -> np.ndarray:
    """H = mt1 exp(j phase) of each row."""
    mt1 = np.array([float(r["mt1"]) for r in rows])
    phase = np.radians([float(r["phase_deg"]) for r in rows])
    return np.asarray(mt1 * np.exp(1j * phase))


def write_frf_csv(points: Sequence[TransmissibilityPoint | Mapping[str, float]], path: Path) -> None:
    """frf.csv: FRF_CSV_COLUMNS, one row per point (sorted by frequency)."""
    rows = _rows(points)
    h = complex_frf(rows)
    table = [
        {**{c: float(r.get(c, math.nan)) for c in FRF_CSV_COLUMNS}, "frf_real": v.real, "frf_imag": v.imag}
        for r, v in zip(rows, h, strict=True)
    ]
    write_table_csv(path, FRF_CSV_COLUMNS, table)


@dataclass(frozen=True)
class UffFrf:
    """One FRF read from a UFF file: rows in curve.csv terms (frequency_hz, mt1, phase_deg and what the
    companions held), the ID lines, and the response/reference nodes."""

    rows: list[dict[str, float]]
    id_lines: tuple[str, ...]
    response: tuple[str, int, int]
    reference: tuple[str, int, int]
    companions: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        return self.id_lines[0].strip() if self.id_lines else ""


def write_frf_uff(
    points: Sequence[TransmissibilityPoint | Mapping[str, float]], path: Path, id_lines: Sequence[str]
) -> None:
    """frf.uff: the FRF and its companions (module docstring); ``id_lines`` (<= 4, each cut to 80 chars)
    describe the rig and the run. Written to a temporary file and renamed: a crash leaves no half file."""
    import pyuff

    rows = _rows(points)
    if len(rows) < 2:
        raise ValueError(f"{path}: UFF 58 needs at least two points, got {len(rows)}")
    x = np.array([float(r["frequency_hz"]) for r in rows])
    companions = []
    for name in COMPANIONS:
        values = np.array([float(r.get(name, math.nan)) for r in rows])
        if np.any(np.isfinite(values)):
            companions.append(_dataset(GENERAL_FUNCTION_TYPE, x, values, [f"{COMPANION_TAG}{name}"]))
    lines = [*[str(line) for line in id_lines][:4], *["NONE"] * (4 - len(id_lines))]
    lines.append(f"{len(companions)} {COUNT_NOTE}")  # the reader can tell a file cut short
    datasets = [_dataset(FRF_FUNCTION_TYPE, x, complex_frf(rows), lines), *companions]
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        # mode "add" on a new file: pyuff's "overwrite" reopens the file for its binary block and truncates it
        pyuff.UFF(str(tmp)).write_sets(datasets, mode="add")
        _set_58b_byte_counts(tmp, [_binary_bytes(d) for d in datasets])
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


_DELIMITER = b"    -1\n"
# the 58b line: I6 (58), 1A1 (b), I6 byte order, I6 float format, I12 ASCII lines, I12 bytes, ...
_58B_HEADER = re.compile(rb"    58b[ \d]{6}[ \d]{6}(?P<lines>[ \d]{12})(?P<bytes>[ \d]{12})")


def _binary_bytes(dataset: Mapping[str, Any]) -> int:
    """Bytes of a 58b dataset's binary record 12 as pyuff writes it (doubles; uneven abscissa: x, then the
    value's real part, then its imaginary part when complex)."""
    per_point = 1 + (2 if np.iscomplexobj(dataset["data"]) else 1)
    return 8 * per_point * len(dataset["x"])


def _set_58b_byte_counts(path: Path, byte_counts: Sequence[int]) -> None:
    """Put the true size of each dataset's binary block into its 58b header (field 6, "number of bytes
    following ASCII lines"), walking the file by the format's structure. pyuff 2.5.8 writes 8 bytes per point
    there whatever the ordinate; its own reader ignores the field, readers that follow the format skip the
    block by it. A file whose structure is not the expected one is an error (nothing is renamed)."""
    data = bytearray(path.read_bytes())
    pos = 0
    for count in byte_counts:
        header = _58B_HEADER.match(data, pos + len(_DELIMITER)) if data.startswith(_DELIMITER, pos) else None
        if header is None or int(header["lines"]) != 11:
            raise ValueError(f"{path}: pyuff wrote an unexpected 58b layout at byte {pos}")
        data[header.start("bytes") : header.end("bytes")] = b"%12d" % count
        block = header.end()
        for _ in range(12):  # the rest of the header line, then the 11 ASCII records
            block = data.index(b"\n", block) + 1
        pos = block + count
        if not data.startswith(_DELIMITER, pos):
            raise ValueError(f"{path}: a 58b binary block is not {count} bytes long")
        pos += len(_DELIMITER)
    if pos != len(data):
        raise ValueError(f"{path}: {len(data) - pos} bytes after the last dataset")
    path.write_bytes(bytes(data))


def _dataset(function_type: int, x: np.ndarray, data: np.ndarray, id_lines: Sequence[str]) -> dict[str, Any]:
    frf = function_type == FRF_FUNCTION_TYPE
    dataset: dict[str, Any] = {
        "type": 58,
        "binary": 1,
        "func_type": function_type,
        "func_id": 1,
        "rsp_ent_name": RESPONSE[0],
        "rsp_node": RESPONSE[1],
        "rsp_dir": RESPONSE[2],
        "ref_ent_name": REFERENCE[0],
        "ref_node": REFERENCE[1],
        "ref_dir": REFERENCE[2],
        "abscissa_spacing": 0,
        "abscissa_spec_data_type": FREQUENCY_DATA_TYPE,
        "abscissa_axis_lab": "Frequency",
        "abscissa_axis_units_lab": "Hz",
        "ordinate_spec_data_type": DISPLACEMENT_DATA_TYPE if frf else 0,
        "ordinate_len_unit_exp": 1 if frf else 0,
        "ordinate_axis_lab": "Displacement" if frf else id_lines[0][len(COMPANION_TAG) :],
        "ordinate_axis_units_lab": "m" if frf else "NONE",
        "orddenom_spec_data_type": DISPLACEMENT_DATA_TYPE if frf else 0,
        "orddenom_len_unit_exp": 1 if frf else 0,
        "orddenom_axis_lab": "Displacement" if frf else "NONE",
        "orddenom_axis_units_lab": "m" if frf else "NONE",
        "x": np.ascontiguousarray(x, dtype=float),
        "data": np.ascontiguousarray(data),
    }
    lines = [*[line[:ID_LINE_CHARS] or "NONE" for line in id_lines], *["NONE"] * 5][:5]
    dataset.update({f"id{i + 1}": line for i, line in enumerate(lines)})
    return dataset


def read_frf_uff(path: Path) -> list[UffFrf]:
    """Every FRF (dataset 58, function type 4) of a UFF file, each with the companions that follow it; a
    ValueError naming the file when it cannot be read or holds no FRF."""
    import pyuff

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    try:
        uff = pyuff.UFF(str(path))
        sets = uff.read_sets() if len(uff.get_set_types()) else []
    except Exception as exc:  # pyuff raises bare Exceptions (and IndexError, ...) on damaged files
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"{path}: not a readable UFF file ({why})") from None
    frfs: list[UffFrf] = []
    for dataset in [sets] if isinstance(sets, dict) else list(sets):
        if dataset.get("type") != 58:
            continue
        if dataset.get("func_type") == FRF_FUNCTION_TYPE:
            frfs.append(_frf(dataset, path))
        elif frfs:
            _attach_companion(frfs[-1], dataset)
    if not frfs:
        raise ValueError(f"{path}: no frequency response function (dataset 58, function type 4) in it")
    for frf in frfs:
        expected = _companion_count(frf.id_lines[4])
        if expected is not None and len(frf.companions) < expected:
            raise ValueError(
                f"{path}: cut short: {len(frf.companions)} of the {expected} companion datasets of "
                f"{frf.label or 'its FRF'} are there"
            )
    return frfs


def _companion_count(line: str) -> int | None:
    """How many companions the writer put after an FRF (its ID line 5), None for a foreign file."""
    count, _, note = line.strip().partition(" ")
    return int(count) if count.isdigit() and note == COUNT_NOTE else None


def _frf(dataset: Mapping[str, Any], path: Path) -> UffFrf:
    x = np.asarray(dataset.get("x", ()), dtype=float)
    h = np.asarray(dataset.get("data", ()))
    if x.size < 2 or x.shape != h.shape or not np.all(np.isfinite(x)) or not np.iscomplexobj(h):
        raise ValueError(f"{path}: an FRF dataset 58 without complex values at finite frequencies")
    rows = [
        {"frequency_hz": float(f), "mt1": float(abs(v)), "phase_deg": math.degrees(float(np.angle(v)))}
        for f, v in zip(x, h, strict=True)
    ]
    return UffFrf(
        rows,
        tuple(str(dataset.get(f"id{i}", "")) for i in range(1, 6)),
        _node(dataset, "rsp"),
        _node(dataset, "ref"),
    )


def _node(dataset: Mapping[str, Any], side: str) -> tuple[str, int, int]:
    return (
        str(dataset.get(f"{side}_ent_name", "")).strip(),
        int(dataset.get(f"{side}_node", 0)),
        int(dataset.get(f"{side}_dir", 0)),
    )


def _attach_companion(frf: UffFrf, dataset: Mapping[str, Any]) -> None:
    """Copy a companion's values into the rows of ``frf`` when it is one of ours, on the FRF's abscissa."""
    name = str(dataset.get("id1", "")).strip()
    if dataset.get("func_type") != GENERAL_FUNCTION_TYPE or not name.startswith(COMPANION_TAG):
        return
    column = name[len(COMPANION_TAG) :]
    x = np.asarray(dataset.get("x", ()), dtype=float)
    values = np.asarray(dataset.get("data", ()))
    frequencies = np.array([r["frequency_hz"] for r in frf.rows])
    if column not in COMPANIONS or np.iscomplexobj(values) or not np.array_equal(x, frequencies):
        return
    for row, value in zip(frf.rows, values.astype(float), strict=True):
        row[column] = float(value)
    frf.companions.append(column)


def run_id_lines(
    title: str, geometry: RigGeometry, rows: Sequence[Mapping[str, float]], run: str
) -> list[str]:
    """UFF ID lines 1-4 of a sweep: what was measured, the rig, its damper, the operating point and the run
    (line 5 is the writer's: how many companion datasets follow)."""
    g = geometry
    pressure = float(np.nanmedian([float(r.get("pressure_pa", math.nan)) for r in rows] or [math.nan]))
    ks = [float(r.get("k", math.nan)) for r in rows]
    zetas = [float(r.get("zeta_a", math.nan)) for r in rows]
    if ks and all(k == 0.0 for k in ks) and all(z == 0.0 for z in zetas):
        operating = f"damper detached (case 1, eq 14); tank {pressure:.4g} Pa abs"
    else:
        operating = (
            f"operating point {pressure:.4g} Pa abs, k {np.nanmean(ks):.4f}, zeta_a {np.nanmean(zetas):.4f}"
        )
    return [
        f"X1/U {title}",
        f"rig: m1 {g.sprung_mass_kg:g} kg, k1 {g.spring_rate_n_per_m:g} N/m, "
        f"zeta1 {g.system_damping_ratio:g}, f1 {g.natural_frequency_hz:.4g} Hz",
        f"damper: d_c {1e3 * g.cylinder_bore_m:g} mm, d_pipe {1e3 * g.pipe_diameter_m:g} mm, "
        f"l_pipe {g.pipe_length_m:g} m, Nt {g.tank_volume_ratio:g}",
        f"{operating}; run {run}",
    ]
