"""What `airdamper view`'s page shows, as JSON-ready state: the sample streams (LVDT base and sprung mass,
tank pressure and setpoint, by their header stamps), the transmissibility curve with 95 % intervals, the
theory at the measured operating point, diagnostics and the parameters it controls.

Samples arrive on the ROS thread (``add_samples``) and wait in a pending list; ``take_samples`` (the server's
tick) moves them into the windowed history and returns them, so a page that connects gets the history as of
the last tick and every later sample exactly once.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from airdamper_rig.estimation.plot import operating_point
from airdamper_rig.estimation.sinefit import Z95
from airdamper_rig.model.frf import frf_maxwell, frf_three_element, magnitude_and_phase_deg
from airdamper_rig.model.geometry import RigGeometry

STREAMS = ("base", "sprung", "pressure", "setpoint")
THEORY_POINTS = 300
OPERATING_POINT_REL_TOL = 1e-3  # recompute the theory when k or zeta_a moves by more than this


@dataclass
class Stream:
    """One sample stream: the last ``window_s`` of stamp time, and what arrived since the last tick."""

    window_s: float
    history: deque[tuple[float, float]] = field(default_factory=deque)
    pending: list[tuple[float, float]] = field(default_factory=list)

    def take(self) -> list[tuple[float, float]]:
        new, self.pending = self.pending, []
        self.history.extend(new)
        if self.history:
            oldest_kept = self.history[-1][0] - self.window_s
            while self.history[0][0] < oldest_kept:
                self.history.popleft()
        return new


def _columns(samples: Sequence[tuple[float, float]]) -> list[list[float]]:
    """[(t, v), ...] -> [[t, ...], [v, ...]] (what the page reads)."""
    return [[t for t, _ in samples], [v for _, v in samples]]


def _finite(value: float) -> float | None:
    """JSON has no NaN: None for a non-finite value."""
    return float(value) if math.isfinite(value) else None


def curve_points(rows: Sequence[Mapping[str, float]]) -> list[dict[str, Any]]:
    """Curve rows -> the page's points, sorted by lambda: Mt1 and phase with their 95 % intervals."""
    points = []
    for r in sorted(rows, key=lambda r: r["lambda"]):
        phase, phase_std = float(r["phase_deg"]), float(r.get("phase_std_deg", math.nan))
        points.append(
            {
                "lambda": _finite(r["lambda"]),
                "frequency_hz": _finite(r["frequency_hz"]),
                "mt1": _finite(r["mt1"]),
                "mt1_low": _finite(r.get("mt1_ci95_low", math.nan)),
                "mt1_high": _finite(r.get("mt1_ci95_high", math.nan)),
                "phase_deg": _finite(phase),
                "phase_low": _finite(phase - Z95 * phase_std),
                "phase_high": _finite(phase + Z95 * phase_std),
                "converged": bool(r.get("converged", 0.0)),
            }
        )
    return points


def theory_curves(geometry: RigGeometry, k: float, zeta_a: float, lambda_max: float) -> dict[str, Any]:
    """The paper's Maxwell model and the physical three-element model at (k, zeta_a), lambda 0.05..max."""
    grid = np.linspace(0.05, max(2.2, lambda_max), THEORY_POINTS)
    zeta1, nt = geometry.system_damping_ratio, geometry.tank_volume_ratio
    mag_m, ph_m = magnitude_and_phase_deg(frf_maxwell(grid, k, zeta_a, zeta1))
    mag_p, ph_p = magnitude_and_phase_deg(frf_three_element(grid, k, zeta_a, zeta1, nt))
    rounded = [np.round(a, 6).tolist() for a in (grid, mag_m, ph_m, mag_p, ph_p)]
    return {
        "k": k,
        "zeta_a": zeta_a,
        "lambda": rounded[0],
        "maxwell": rounded[1],
        "maxwell_phase": rounded[2],
        "physical": rounded[3],
        "physical_phase": rounded[4],
    }


class ViewState:
    """Thread-safe state behind the live page (ROS thread writes, server thread reads)."""

    def __init__(self, window_s: float = 10.0) -> None:
        self.window_s = window_s
        self._lock = threading.Lock()
        self.streams = {name: Stream(window_s) for name in STREAMS}
        self.rows: list[dict[str, float]] = []
        self.geometry: RigGeometry | None = None
        self.live_k = math.nan
        self.live_zeta_a = math.nan
        self.diagnostics: dict[str, dict[str, Any]] = {}
        self.parameters: dict[str, Any] = {}
        self.curve_version = 0  # bumped when the curve or the theory changes
        self._theory: dict[str, Any] | None = None
        self._theory_source = ""

    # -- writers (ROS thread) ----------------------------------------------------------------------------
    def add_samples(self, stream: str, stamps_s: Sequence[float], values: Sequence[float]) -> None:
        with self._lock:
            self.streams[stream].pending.extend(
                (float(t), float(v)) for t, v in zip(stamps_s, values, strict=True) if math.isfinite(v)
            )

    def set_curve(self, rows: Sequence[Mapping[str, float]]) -> None:
        with self._lock:
            self.rows = [dict(r) for r in rows]
            self._update_theory(force=True)

    def set_live_operating_point(self, k: float | None = None, zeta_a: float | None = None) -> None:
        """The k / zeta_a the damper pressure implies now (/damper/k, /damper/zeta_a)."""
        with self._lock:
            if k is not None:
                self.live_k = float(k)
            if zeta_a is not None:
                self.live_zeta_a = float(zeta_a)
            self._update_theory(force=False)

    def set_geometry(self, geometry: RigGeometry) -> None:
        with self._lock:
            self.geometry = geometry
            self._update_theory(force=True)

    def set_diagnostic(self, name: str, level: int, message: str, values: Mapping[str, str]) -> None:
        with self._lock:
            self.diagnostics[name] = {
                "name": name,
                "level": int(level),
                "message": message,
                "values": dict(values),
            }

    def set_parameter(self, full_name: str, value: Any) -> None:
        with self._lock:
            self.parameters[full_name] = value

    # -- theory ------------------------------------------------------------------------------------------
    def operating_point(self) -> tuple[float, float, str] | None:
        """(k, zeta_a, source): the median over the measured points, else the live values, else None."""
        if self.geometry is not None and self.rows:
            op = operating_point(self.rows, self.geometry)
            if op is not None:
                return op[0], op[1], "measured points"
        if (
            math.isfinite(self.live_k)
            and math.isfinite(self.live_zeta_a)
            and self.live_k > 0 < self.live_zeta_a
        ):
            return self.live_k, self.live_zeta_a, "damper pressure now"
        return None

    def _update_theory(self, force: bool) -> None:
        geometry = self.geometry
        op = self.operating_point() if geometry is not None else None
        if geometry is None or op is None:
            if self._theory is not None or force:
                self._theory, self.curve_version = None, self.curve_version + 1
            return
        k, zeta_a, source = op
        old = self._theory
        moved = old is None or any(
            abs(new - old[key]) > OPERATING_POINT_REL_TOL * abs(old[key])
            for key, new in (("k", k), ("zeta_a", zeta_a))
        )
        if force or moved or source != self._theory_source:
            lambda_max = max((r["lambda"] for r in self.rows), default=0.0) * 1.1
            self._theory = theory_curves(geometry, k, zeta_a, lambda_max)
            self._theory_source = source
            self.curve_version += 1

    # -- readers (server thread) -------------------------------------------------------------------------
    def take_samples(self) -> dict[str, list[list[float]]]:
        """The samples that arrived since the last call, per stream (empty streams left out)."""
        with self._lock:
            taken = {name: s.take() for name, s in self.streams.items()}
        return {name: _columns(samples) for name, samples in taken.items() if samples}

    def curve_message(self) -> dict[str, Any]:
        with self._lock:
            theory = None if self._theory is None else {**self._theory, "source": self._theory_source}
            return {"op": "curve", "points": curve_points(self.rows), "theory": theory}

    def diagnostics_message(self) -> dict[str, Any]:
        with self._lock:
            return {
                "op": "diagnostics",
                "statuses": sorted(self.diagnostics.values(), key=lambda s: s["name"]),
            }

    def parameters_message(self) -> dict[str, Any]:
        with self._lock:
            return {"op": "params", "values": dict(self.parameters)}

    def snapshot(self) -> list[dict[str, Any]]:
        """Everything a page that just connected needs, as the messages it would have received."""
        with self._lock:
            history = {name: _columns(list(s.history)) for name, s in self.streams.items()}
        return [
            {"op": "hello", "window_s": self.window_s, "streams": list(STREAMS)},
            {"op": "samples", "streams": history},
            self.curve_message(),
            self.diagnostics_message(),
            self.parameters_message(),
        ]
