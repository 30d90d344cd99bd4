"""The sweep's stepping logic, without ROS: which frequencies, when the pressure has landed, which point
belongs to which step, what to tell the user. ``airdamper sweep`` wires it to the graph.

The sweep moves to the next frequency the moment the estimator's point for the current one arrives; the cam
ramps fast (cam_motor ``ramp_hz_per_s``, 5 Hz/s), so a step is over in well under a cycle and the estimator's
settle prediction (poles of the model at the operating point, the measured cam approach) decides when the
window starts. After a pressure change the sweep waits only until the pressure has landed: it does not wait
for the tank gas a fill warmed (or a vent cooled) to come back to the wall temperature. The pressure
controller observes that gas and reports k and zeta_a of the damper as it acts, so each point carries the
operating point of its own window, and the theory is evaluated there (:func:`physical_mt1`,
:func:`airdamper_rig.model.thermal.operating_point_frf`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from statistics import NormalDist

import numpy as np

from airdamper_rig.contract import GRAPH_NODE_NAMES
from airdamper_rig.estimation.curve import TransmissibilityPoint
from airdamper_rig.estimation.dwell import DwellRecord
from airdamper_rig.model import frf
from airdamper_rig.model.damper import k_at_pressure
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.thermal import operating_point_frf

# lambda = w / w1: 0.5 .. 2.0, denser near resonance
DEFAULT_LAMBDAS = (0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 1.3, 1.4, 1.6, 1.8, 2.0)
MATCH_REL = 0.02  # a point belongs to a step when its frequency is within this of the commanded one
LANDED_WINDOW_S = 0.5  # the pressure has landed when this much of it sits within ...
LANDED_BAND = 5e-3  # ... this fraction of the setpoint (the pressure loop's step band)


def parse_lambdas(text: str) -> list[float]:
    """'0.8,1.0,1.2' or 'START:STOP:STEP' (inclusive) -> frequency ratios; ValueError on bad input."""
    text = text.strip()
    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            if not step > 0 or stop < start:
                raise ValueError
            count = math.floor((stop - start) / step + 1e-9) + 1
            values = [round(start + i * step, 10) for i in range(count)]
        else:
            values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--lambda must be a list '0.8,1.0' or START:STOP:STEP, got {text!r}") from None
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"--lambda values must be finite and > 0, got {text!r}")
    return values


# nodes whose restart spoils the point being measured (the Foxglove bridge and recorders do not)
MEASURING_NODES = frozenset(GRAPH_NODE_NAMES)


@dataclass
class NodeStarts:
    """Node (re)starts, seen in the graph: every node has a /parameter_events publisher, and a restarted
    node's publisher has a new endpoint GID. (Its parameter declarations are no sign: they are published
    before any subscriber has matched, and lost.) Fed from the sweep's loop, in one thread."""

    watched: frozenset[str] = MEASURING_NODES
    _known: dict[str, set[bytes]] = field(default_factory=dict)
    _pending: set[str] = field(default_factory=set)

    def observe(self, endpoints: Iterable[tuple[str, bytes]]) -> None:
        """The (node name, endpoint GID) pairs publishing now; a new GID of a node seen before is a start."""
        for node, gid in endpoints:
            name = node.rsplit("/", 1)[-1]
            if name not in self.watched:
                continue
            known = self._known.setdefault(name, set())
            if known and gid not in known:
                self._pending.add(name)
            known.add(gid)

    def take(self) -> list[str]:
        """The nodes started since the last call (sorted, each once)."""
        started, self._pending = sorted(self._pending), set()
        return started


def target_rel_std_for(max_rel_error: float, n_points: int, confidence: float = 0.95) -> float:
    """The mt1_std/mt1 at which ``n_points`` independent points all lie within ``max_rel_error`` of the truth
    with joint probability ``confidence`` (Sidak: each point's two-sided interval at confidence^(1/n)).

    17 points within 0.1 % at 95 %: z = 2.97, so 3.4e-4. The points' own std is honest (95 % interval
    coverage 94-96 % in the estimator's Monte Carlo, docs/estimator.md), so the bound holds as stated.
    """
    if not (math.isfinite(max_rel_error) and 0 < max_rel_error < 1):
        raise ValueError(f"the maximum error must be a relative error in (0, 1), got {max_rel_error}")
    if n_points < 1 or not 0 < confidence < 1:
        raise ValueError(f"need n_points >= 1 and 0 < confidence < 1, got {n_points}, {confidence}")
    per_point = confidence ** (1.0 / n_points)
    return max_rel_error / NormalDist().inv_cdf(0.5 + per_point / 2.0)


def accepts_point(point: Mapping[str, float], commanded_hz: float, not_before_s: float) -> bool:
    """A point answers the step at ``commanded_hz`` when its frequency matches and its window starts at or
    after ``not_before_s`` (the moment a restart was seen, stamp time; -inf when none was)."""
    return matches(point["frequency_hz"], commanded_hz) and point["t_start_s"] >= not_before_s


def matches(frequency_hz: float, commanded_hz: float) -> bool:
    """A point (or dwell) at ``frequency_hz`` belongs to the step commanded at ``commanded_hz``."""
    return abs(frequency_hz - commanded_hz) <= MATCH_REL * commanded_hz


def pressure_settled(
    samples: Sequence[tuple[float, float]], setpoint_pa: float, window_s: float, rel_tol: float
) -> bool:
    """The (stamp [s], pressure [Pa]) samples span at least the last ``window_s`` (stamp time), and the
    mean of each half of that window is within ``rel_tol`` of the setpoint (means: the transducer's noise
    alone may be a large part of a tight band; two halves: a pressure still on its way fails)."""
    if not samples or not math.isfinite(setpoint_pa):
        return False
    newest = samples[-1][0]
    if newest - samples[0][0] < window_s:
        return False
    middle = newest - 0.5 * window_s
    halves = (
        [p for t, p in samples if newest - window_s <= t < middle],
        [p for t, p in samples if t >= middle],
    )
    return all(half and abs(sum(half) / len(half) - setpoint_pa) <= rel_tol * setpoint_pa for half in halves)


@dataclass(frozen=True)
class PressureChange:
    """A target change as the sweep saw it [Pa abs; s of stamp time], and the valve-limited time of its
    pressure step (full opening, the nominal valve; inf: the valve cannot get there)."""

    from_pa: float
    to_pa: float
    changed_s: float
    landed_s: float
    valve_limited_s: float

    @property
    def landing_s(self) -> float:
        return self.landed_s - self.changed_s

    def describe(self) -> str:
        return (
            f"pressure {self.from_pa:.6g} -> {self.to_pa:.6g} Pa: landed (+-{100 * LANDED_BAND:g} % over "
            f"{LANDED_WINDOW_S:g} s) {self.landing_s:.2f} s after the target change; valve-limited "
            f"{self.valve_limited_s:.2f} s"
        )


def first_point_timing(change: PressureChange, first: DwellRecord | None) -> dict[str, float]:
    """What the way from a target change to the first point cost [s of stamp time], beside its physical
    limit: the valve-limited pressure step plus the first point's own limit (settle from the poles and the
    minimum window, from its frequency's arrival). ``cam_arrival_s``: from the landing (when the sweep
    commands the first frequency) to that frequency's arrival, the cam's ramp and motor lag from rest. NaN
    where the first dwell gave no point."""
    out = {
        "pressure_from_pa": change.from_pa,
        "pressure_to_pa": change.to_pa,
        "changed_s": change.changed_s,
        "pressure_landed_s": change.landing_s,
        "valve_limited_s": change.valve_limited_s,
        "cam_arrival_s": math.nan,
        "first_point_s": math.nan,
        "first_point_limit_s": math.nan,
        "ratio": math.nan,
    }
    if first is not None and first.point and math.isfinite(first.physical_limit_s):
        out["cam_arrival_s"] = first.t_start_s - change.landed_s
        out["first_point_s"] = first.window_end_s - change.changed_s
        out["first_point_limit_s"] = change.valve_limited_s + first.physical_limit_s
        out["ratio"] = out["first_point_s"] / out["first_point_limit_s"]
    return out


def physical_mt1(row: Mapping[str, float], geometry: RigGeometry) -> float:
    """|X1/U| of the physical (three-element) model at the operating point a row reports: its k and zeta_a
    are the damper's as it acted (the tank gas possibly warmer or colder than the wall), their ratio to the
    wall-temperature k at its pressure is the spring factor (1 for rows without a pressure)."""
    factor = 1.0
    pressure = float(row.get("pressure_pa", math.nan))
    if math.isfinite(pressure) and pressure > 0.0:
        factor = float(row["k"]) / float(k_at_pressure(geometry, pressure))
    return float(
        np.abs(
            operating_point_frf(
                row["lambda"],
                row["k"],
                row["zeta_a"],
                geometry.system_damping_ratio,
                geometry.tank_volume_ratio,
                factor,
            )
        )
    )


def select_points(lambdas: Sequence[float], rows: Sequence[Mapping[str, float]]) -> list[Mapping[str, float]]:
    """The first point per commanded lambda (each row used once), in sweep order."""
    chosen: list[Mapping[str, float]] = []
    for lam in lambdas:
        for row in rows:
            if matches(row["lambda"], lam) and not any(row is c for c in chosen):
                chosen.append(row)
                break
    return chosen


def missing_reasons(
    lambdas: Sequence[float],
    natural_frequency_hz: float,
    points: Sequence[Mapping[str, float]],
    dwells: Sequence[DwellRecord],
) -> dict[float, str]:
    """lambda -> why no point arrived for it (the estimator's dwell reasons at that frequency; 'no dwell
    at this frequency was recorded' when it never saw one)."""
    out = {}
    for lam in lambdas:
        if any(matches(p["lambda"], lam) for p in points):
            continue
        f = lam * natural_frequency_hz
        reasons = [d.reason for d in dwells if matches(d.frequency_hz, f) and not d.point]
        out[lam] = "; ".join(dict.fromkeys(reasons)) or "no dwell at this frequency was recorded"
    return out


def timing_text(dwells: Sequence[DwellRecord]) -> str:
    """Measured time per point (from the frequency's arrival to the end of its window) next to the
    physical limit (settle time predicted from the poles + minimum window); '' without such dwells."""
    done = [d for d in dwells if d.point and math.isfinite(d.physical_limit_s)]
    if not done:
        return ""
    took = float(np.mean([d.time_to_point_s for d in done]))
    limit = float(np.mean([d.physical_limit_s for d in done]))
    return (
        f"time per point from the frequency's arrival: {took:.2f} s; physical limit (settle from the poles "
        f"+ minimum window): {limit:.2f} s; ratio {took / limit:.2f}"
    )


def plant_time_per_point(points: Sequence[Mapping[str, float]]) -> list[float]:
    """Data (plant) time between the ends of successive points' windows [s], in sweep order."""
    ends = [float(p["t_end_s"]) for p in points]
    return [b - a for a, b in itertools.pairwise(ends)]


def summary_text(points: Sequence[TransmissibilityPoint | Mapping[str, float]], geometry: RigGeometry) -> str:
    """Peak and lambda at peak, measured vs physical and paper theory at the mean operating point."""
    rows = [p.as_row() if isinstance(p, TransmissibilityPoint) else p for p in points]
    lam = np.array([r["lambda"] for r in rows])
    mt1 = np.array([r["mt1"] for r in rows])
    k = float(np.nanmean([r["k"] for r in rows]))
    zeta_a = float(np.nanmean([r["zeta_a"] for r in rows]))
    zeta1, nt = geometry.system_damping_ratio, geometry.tank_volume_ratio
    lines = [
        f"operating point (mean of the rows): k = {k:.4f}, zeta_a = {zeta_a:.4f}",
        " lambda   Mt1 meas  +/- std    physical  error    paper",
    ]
    for r in rows:
        phys = physical_mt1(r, geometry)
        paper = float(np.abs(frf.frf_maxwell(r["lambda"], r["k"], r["zeta_a"], zeta1)))
        lines.append(
            f" {r['lambda']:6.3f}  {r['mt1']:8.4f}  {r['mt1_std']:8.1e}  {phys:8.4f}  "
            f"{100 * (r['mt1'] / phys - 1):+6.2f}%  {paper:7.4f}"
        )
    grid = np.linspace(0.3, 2.5, 4401)
    pressure = float(np.nanmean([r.get("pressure_pa", math.nan) for r in rows]))
    factor = k / float(k_at_pressure(geometry, pressure)) if math.isfinite(pressure) and pressure > 0 else 1.0
    phys_curve = np.abs(operating_point_frf(grid, k, zeta_a, zeta1, nt, factor))
    paper_curve = np.abs(frf.frf_maxwell(grid, k, zeta_a, zeta1))
    i = int(np.argmax(mt1))
    lines.append(f"peak measured: Mt1 = {mt1[i]:.4f} at lambda = {lam[i]:.3f} (of the swept points)")
    lines.append(
        f"peak physical theory: Mt1 = {phys_curve.max():.4f} at lambda = {grid[phys_curve.argmax()]:.3f}"
    )
    lines.append(
        f"peak paper theory:    Mt1 = {paper_curve.max():.4f} at lambda = {grid[paper_curve.argmax()]:.3f}"
    )
    per_point = plant_time_per_point(rows)
    if per_point:
        first = float(rows[0]["t_end_s"]) - float(rows[0]["t_start_s"])
        lines.append(
            f"plant time: {sum(per_point):.1f} s for points 2..{len(rows)} "
            f"({np.mean(per_point):.2f} s per point; the first point's window {first:.2f} s)"
        )
    return "\n".join(lines)
