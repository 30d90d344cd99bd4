"""Identify the real rig from measured transmissibility curves (pure numpy/scipy, no ROS).

Weighted least squares of the model's complex FRF X1/U to the measured Mt1 and phase, each weighted by its
std (plus the frequency's std through the model's slope: effective variance), over one curve or several
curves at different pressures jointly. Before and after the fit the Fisher information of the free set is
checked: a set the data cannot separate is refused with one line. Uncertainties come from the Jacobian
(covariance = inverse Fisher matrix; scaled by chi2/dof only when the misfit is significant, p < 0.01).

Parameters, reported at the reference pressure p_ref (the first curve's operating pressure, Pa absolute):
  natural_frequency_hz  f1 = sqrt(k1 / m1) / 2 pi  (suspension spring and sprung mass alone)
  system_damping_ratio  zeta1
  k                     k_a(p_ref) / k1
  zeta_a                c_a / (2 sqrt(k_a(p_ref) m1))
A row at pressure p sees k(p) = k p / p_ref and zeta_a(p) = zeta_a sqrt(p_ref / p): the air spring k_a grows
as p and the capillary dashpot c_a does not depend on p (docs/physics.md). If k is not free it is derived from
the geometry: k = k_a(p_ref) / (m1 (2 pi f1)^2). Fixed parameters keep their nominal values. The sprung mass
m1 cannot be identified from a transmissibility (only ratios enter): the implied spring rate assumes it.

Why the default free set is (f1, zeta1, zeta_a): with Nt = 60 the cylinder spring's corner lies far above the
measured band, so one curve pins down only k1 + k_a and c1 + c_a at first order; f1, zeta1 and k together
are singular (1 - R^2 = 1e-8, R their multiple correlation, for the default 17-point curve). Curves at
several pressures separate k from f1 (k_a scales with p), so joint fits free k as well.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2 as chi2_distribution

from airdamper_rig.estimation.sinefit import Z95
from airdamper_rig.model import damper, frf, optima
from airdamper_rig.model.geometry import DEFAULT_GEOMETRY, RigGeometry

PARAMETERS: tuple[str, ...] = ("natural_frequency_hz", "system_damping_ratio", "k", "zeta_a")
DEFAULT_FREE: tuple[str, ...] = ("natural_frequency_hz", "system_damping_ratio", "zeta_a")
JOINT_FREE: tuple[str, ...] = PARAMETERS
FIT_MODELS: tuple[str, ...] = ("physical", "paper")
MIN_POINTS = 5
"""Fewest usable points per curve (magnitude and phase each give a residual)."""
JOINT_PRESSURE_RATIO = 1.3
"""Curves whose operating pressures span at least this ratio free k by default (k_a scales with p)."""
SINGULAR_TOLERANCE = 1e-6
"""A free parameter whose 1 - R^2 (R: multiple correlation with the other free ones) is below this is not
identifiable: the default single-curve set sits at about 5e-4, all four free on one curve at about 1e-8."""
MISFIT_P_VALUE = 0.01
"""Below this chi2 p-value the model does not explain the data within its stds: the covariance is scaled."""
LOG_LIMIT = 25.0
"""Log-parameters are clipped to +/- this while the solver explores (no overflow to inf / nan)."""
SHIFT_SIGMAS = 3.0
SHIFT_MIN_REL = 0.01
"""A parameter is reported as differing from nominal when it does by more than 3 std and 1 %."""


class IdentificationError(ValueError):
    """The curves cannot be fitted (too few points, a singular free set, a runaway fit): one line."""


@dataclass(frozen=True)
class MeasuredCurve:
    """The usable rows of one measured curve (SI; phase of the sprung mass relative to the base)."""

    frequency_hz: np.ndarray
    mt1: np.ndarray
    phase_deg: np.ndarray
    mt1_std: np.ndarray
    phase_std_deg: np.ndarray
    pressure_pa: np.ndarray  # operating pressure of each row [Pa abs]
    frequency_std_hz: np.ndarray
    label: str = ""
    spring_factor: np.ndarray | None = None  # per row: tank spring over that at T0 (None: all 1)

    @property
    def spring_factors(self) -> np.ndarray:
        """(1 + T / T0) / 2 of each row's tank gas (model/thermal.py), 1 where the gas was at T0."""
        return np.ones(self.frequency_hz.shape) if self.spring_factor is None else self.spring_factor

    @property
    def size(self) -> int:
        return int(self.frequency_hz.size)

    @property
    def operating_pressure_pa(self) -> float:
        """Median operating pressure of the rows [Pa abs]."""
        return float(np.median(self.pressure_pa))


def curve_from_rows(
    rows: Sequence[Mapping[str, float]],
    geometry: RigGeometry = DEFAULT_GEOMETRY,
    *,
    label: str = "",
    pressure_pa: float | None = None,
) -> MeasuredCurve:
    """A MeasuredCurve from curve.csv rows (estimation.curve.read_curve_csv), keeping the usable rows.

    Usable: finite frequency > 0, mt1 > 0, mt1_std > 0 and phase. phase_std_deg defaults to mt1_std / mt1 in
    radians (circular ratio noise, as the estimator's sine fits give). The pressure of a row is
    ``pressure_pa`` when given, else its pressure_pa column, else the pressure the row's nominal k implies.
    A row with both pressure_pa and k measured the damper as it acted, its tank gas possibly warmer or colder
    than the wall (the pressure controller's observer): k over the nominal k at that pressure is the row's
    spring factor (fit with the nominal geometry the controller used).
    """
    kept: list[tuple[float, ...]] = []
    for row in rows:
        f, mt1, phase, std = (
            float(row.get(c, math.nan)) for c in ("frequency_hz", "mt1", "phase_deg", "mt1_std")
        )
        if not (_positive(f) and _positive(mt1) and _positive(std) and math.isfinite(phase)):
            continue
        phase_std = float(row.get("phase_std_deg", math.nan))
        if not _positive(phase_std):
            phase_std = math.degrees(std / mt1)
        p = pressure_pa if pressure_pa is not None else _row_pressure(row, geometry)
        f_std = float(row.get("frequency_std_hz", 0.0))
        factor = 1.0 if pressure_pa is not None else _row_spring_factor(row, geometry)
        kept.append((f, mt1, phase, std, phase_std, p, f_std if math.isfinite(f_std) else 0.0, factor))
    kept.sort()
    c = np.array(kept, dtype=float).reshape(-1, 8).T
    curve = MeasuredCurve(c[0], c[1], c[2], c[3], c[4], c[5], c[6], label=label, spring_factor=c[7])
    missing = ~np.isfinite(curve.pressure_pa) | (curve.pressure_pa <= 0)
    if curve.size and np.any(missing):
        raise IdentificationError(
            f"{label or 'curve'}: {int(missing.sum())} row(s) without an operating pressure "
            "(no pressure_pa or k column): give the pressure"
        )
    return curve


def _positive(value: float) -> bool:
    return math.isfinite(value) and value > 0.0


def _row_pressure(row: Mapping[str, float], geometry: RigGeometry) -> float:
    p = float(row.get("pressure_pa", math.nan))
    if _positive(p):
        return p
    k = float(row.get("k", math.nan))  # k in nominal terms: k_a(p) / k1_nominal
    if _positive(k):
        return k * geometry.spring_rate_n_per_m / _tank_spring_per_pa(geometry)
    return math.nan


WARM_FACTOR_RANGE = (0.8, 1.5)  # a spring factor outside this (T/T0 0.6-2.0) is another geometry's k: 1


def _row_spring_factor(row: Mapping[str, float], geometry: RigGeometry) -> float:
    p, k = float(row.get("pressure_pa", math.nan)), float(row.get("k", math.nan))
    if not (_positive(p) and _positive(k)):
        return 1.0
    factor = k * geometry.spring_rate_n_per_m / (_tank_spring_per_pa(geometry) * p)
    low, high = WARM_FACTOR_RANGE
    return factor if low <= factor <= high else 1.0


def _tank_spring_per_pa(geometry: RigGeometry) -> float:
    """k_a / p [N/(m Pa)] of the geometry (eq 1)."""
    return damper.spring_per_pi_over_nt_m(geometry) / geometry.tank_volume_ratio


def rig_parameters(geometry: RigGeometry, pressure_pa: float) -> dict[str, float]:
    """The four PARAMETERS of a rig geometry at an absolute pressure [Pa] (the truth of a known rig)."""
    props = damper.damper_properties(geometry, pressure_pa)
    return {
        "natural_frequency_hz": geometry.natural_frequency_hz,
        "system_damping_ratio": geometry.system_damping_ratio,
        "k": float(props.k),
        "zeta_a": float(props.zeta_a),
    }


def rig_frf(
    geometry: RigGeometry,
    frequency_hz: float | np.ndarray,
    pressure_pa: float | np.ndarray,
    model: str = "physical",
) -> np.ndarray:
    """X1/U of a rig ``geometry`` at absolute pressure(s) [Pa] and excitation frequencies [Hz]."""
    props = damper.damper_properties(geometry, pressure_pa)
    lam = np.asarray(frequency_hz, dtype=float) / geometry.natural_frequency_hz
    return frf.frf_model(
        model, lam, props.k, props.zeta_a, geometry.system_damping_ratio, geometry.tank_volume_ratio
    )


def model_curve(
    geometry: RigGeometry,
    pressure_pa: float,
    frequency_hz: Sequence[float] | np.ndarray,
    *,
    mt1_rel_std: float = 3e-4,
    model: str = "physical",
    label: str = "",
) -> MeasuredCurve:
    """The exact (noise-free) curve of ``geometry`` at ``pressure_pa``, with the stds of circular ratio noise
    of relative std ``mt1_rel_std``: mt1_std = mt1_rel_std Mt1, phase std = mt1_rel_std in radians."""
    f = np.asarray(frequency_hz, dtype=float)
    h = rig_frf(geometry, f, pressure_pa, model)
    return MeasuredCurve(
        frequency_hz=f,
        mt1=np.abs(h),
        phase_deg=np.degrees(np.angle(h)),
        mt1_std=mt1_rel_std * np.abs(h),
        phase_std_deg=np.full(f.shape, math.degrees(mt1_rel_std)),
        pressure_pa=np.full(f.shape, float(pressure_pa)),
        frequency_std_hz=np.zeros(f.shape),
        label=label,
    )


def synthetic_curve(
    geometry: RigGeometry,
    pressure_pa: float,
    frequency_hz: Sequence[float] | np.ndarray,
    rng: np.random.Generator,
    *,
    mt1_rel_std: float = 3e-4,
    model: str = "physical",
    label: str = "",
) -> MeasuredCurve:
    """A curve measured on ``geometry`` at ``pressure_pa``: model_curve plus Gaussian noise of its stds."""
    exact = model_curve(
        geometry, pressure_pa, frequency_hz, mt1_rel_std=mt1_rel_std, model=model, label=label
    )
    shape = exact.frequency_hz.shape
    return dataclasses.replace(
        exact,
        mt1=exact.mt1 + exact.mt1_std * rng.standard_normal(shape),
        phase_deg=exact.phase_deg + exact.phase_std_deg * rng.standard_normal(shape),
    )


@dataclass(frozen=True)
class Estimate:
    """One estimated (or derived) quantity: value, std from the Jacobian, nominal value, free or derived."""

    value: float
    std: float
    nominal: float = math.nan
    free: bool = False

    @property
    def ci95(self) -> tuple[float, float]:
        return self.value - Z95 * self.std, self.value + Z95 * self.std

    @property
    def change_from_nominal(self) -> float:
        """value / nominal - 1."""
        return self.value / self.nominal - 1.0

    def differs_from_nominal(self) -> bool:
        """More than SHIFT_SIGMAS std and SHIFT_MIN_REL away from nominal."""
        gap = abs(self.value - self.nominal)
        return gap > SHIFT_SIGMAS * self.std and gap > SHIFT_MIN_REL * abs(self.nominal)

    def as_dict(self) -> dict[str, object]:
        return {
            "value": self.value,
            "std": self.std,
            "ci95": list(self.ci95),
            "nominal": self.nominal,
            "free": self.free,
        }


@dataclass(frozen=True)
class CurveFit:
    """One curve in the fit: its operating point and the fitted model against the data."""

    curve: MeasuredCurve
    pressure_pa: float
    k: Estimate
    zeta_a: Estimate
    frf: np.ndarray  # fitted model X1/U at the curve's rows
    mt1_residual: np.ndarray  # (data - model) / std
    phase_residual: np.ndarray  # (data - model) / std, phase wrapped to (-180, 180]

    @property
    def chi2(self) -> float:
        return float(np.sum(self.mt1_residual**2) + np.sum(self.phase_residual**2))

    def as_dict(self) -> dict[str, object]:
        mt1_model, phase_model = frf.magnitude_and_phase_deg(self.frf)
        c = self.curve
        points = [
            {
                "frequency_hz": float(c.frequency_hz[i]),
                "pressure_pa": float(c.pressure_pa[i]),
                "mt1": float(c.mt1[i]),
                "mt1_std": float(c.mt1_std[i]),
                "mt1_model": float(mt1_model[i]),
                "mt1_residual": float(self.mt1_residual[i]),
                "phase_deg": float(c.phase_deg[i]),
                "phase_std_deg": float(c.phase_std_deg[i]),
                "phase_model_deg": float(phase_model[i]),
                "phase_residual": float(self.phase_residual[i]),
            }
            for i in range(c.size)
        ]
        return {
            "label": c.label,
            "pressure_pa": self.pressure_pa,
            "k": self.k.as_dict(),
            "zeta_a": self.zeta_a.as_dict(),
            "chi2": self.chi2,
            "points": points,
        }


@dataclass(frozen=True)
class FitResult:
    """Identified parameters (at reference_pressure_pa) with uncertainty, the fit's statistics, per-curve
    operating points and residuals, and the physical quantities the fit implies."""

    model: str
    free: tuple[str, ...]
    reference_pressure_pa: float
    parameters: dict[str, Estimate]  # PARAMETERS at the reference pressure
    implied: dict[str, Estimate]  # spring rate, effective pipe diameter, k_a, c_a, air spring ratio
    curves: list[CurveFit]
    chi2: float
    dof: int
    p_value: float
    covariance_scaled: bool  # True when the misfit was significant and the covariance scaled by chi2/dof
    correlation: np.ndarray  # free x free
    nominal_geometry: RigGeometry
    geometry: RigGeometry  # the identified rig, in the nominal geometry's terms (see identified_geometry)

    @property
    def chi2_per_dof(self) -> float:
        return self.chi2 / self.dof

    def findings(self) -> list[str]:
        """What the fit implies for the physical rig, one sentence each."""
        return _findings(self)

    def as_dict(self) -> dict[str, object]:
        """The JSON object of `airdamper fit --json`."""
        out: dict[str, object] = {name: self.parameters[name].as_dict() for name in PARAMETERS}
        out.update(
            model=self.model,
            free=list(self.free),
            reference_pressure_pa=self.reference_pressure_pa,
            chi2=self.chi2,
            dof=self.dof,
            chi2_per_dof=self.chi2_per_dof,
            p_value=self.p_value,
            covariance_scaled=self.covariance_scaled,
            correlation={"names": list(self.free), "matrix": self.correlation.tolist()},
            implied={name: e.as_dict() for name, e in self.implied.items()},
            curves=[c.as_dict() for c in self.curves],
            identified_geometry=self.geometry.as_dict(),
            findings=self.findings(),
        )
        return out


# ---- the fit ---------------------------------------------------------------------------------------------
@dataclass
class _Problem:
    """The stacked rows of all curves and the map from the free log-parameters x to the model."""

    geometry: RigGeometry
    model: str
    free: tuple[str, ...]
    reference_pressure_pa: float
    fixed: dict[str, float]  # nominal values of the fixed parameters, start values of the free ones
    f: np.ndarray
    p: np.ndarray
    factor: np.ndarray
    mt1: np.ndarray
    phase_rad: np.ndarray
    mt1_var: np.ndarray
    phase_var: np.ndarray
    f_var: np.ndarray
    sigma_mt1: np.ndarray = field(init=False)
    sigma_phase: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.sigma_mt1, self.sigma_phase = np.sqrt(self.mt1_var), np.sqrt(self.phase_var)

    def values(self, x: np.ndarray) -> dict[str, float]:
        """The four parameters at the reference pressure for free log-parameters x."""
        v = dict(self.fixed)
        v.update(zip(self.free, np.exp(np.clip(x, -LOG_LIMIT, LOG_LIMIT)).tolist(), strict=True))
        if "k" not in self.free:
            v["k"] = _tank_spring_per_pa(self.geometry) * self.reference_pressure_pa / self._k1(v)
        return v

    def _k1(self, v: Mapping[str, float]) -> float:
        return self.geometry.sprung_mass_kg * (2.0 * math.pi * v["natural_frequency_hz"]) ** 2

    def frf_at(self, x: np.ndarray, f: np.ndarray, p: np.ndarray, factor: np.ndarray) -> np.ndarray:
        """The model at frequencies ``f``, pressures ``p`` and tank spring factors ``factor`` (a warm tank
        acts as the same tank at p x factor, its cylinder spring staying at p: Nt / factor)."""
        v = self.values(x)
        ratio = p * factor / self.reference_pressure_pa
        return frf.frf_model(
            self.model,
            f / v["natural_frequency_hz"],
            v["k"] * ratio,
            v["zeta_a"] / np.sqrt(ratio),
            v["system_damping_ratio"],
            self.geometry.tank_volume_ratio / factor,
        )

    def residuals(self, x: np.ndarray) -> np.ndarray:
        h = self.frf_at(x, self.f, self.p, self.factor)
        phase_error = np.angle(h * np.exp(-1j * self.phase_rad))  # model - data, wrapped
        return np.concatenate([(np.abs(h) - self.mt1) / self.sigma_mt1, phase_error / self.sigma_phase])

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        return _central_jacobian(self.residuals, x)

    def reweight(self, x: np.ndarray) -> None:
        """Effective variance: add (dy/df)^2 var(f) of the model's slope at x to each row's variance."""
        if not np.any(self.f_var > 0):
            return
        df = 1e-6 * self.f
        hi = self.frf_at(x, self.f + df, self.p, self.factor)
        lo = self.frf_at(x, self.f - df, self.p, self.factor)
        dmag = (np.abs(hi) - np.abs(lo)) / (2 * df)
        dphase = np.angle(hi * np.conj(lo)) / (2 * df)
        self.sigma_mt1 = np.sqrt(self.mt1_var + dmag**2 * self.f_var)
        self.sigma_phase = np.sqrt(self.phase_var + dphase**2 * self.f_var)


def fit_curves(
    curves: Sequence[MeasuredCurve],
    geometry: RigGeometry = DEFAULT_GEOMETRY,
    *,
    model: str = "physical",
    free: Sequence[str] | None = None,
) -> FitResult:
    """Identify the rig from one or more curves (jointly); ``geometry`` is the nominal rig.

    ``free`` defaults to DEFAULT_FREE, or JOINT_FREE when the curves' pressures span JOINT_PRESSURE_RATIO.
    A curve that does not cross its resonance is fitted too: its flank carries the model's parameters, with
    wider (and honest) intervals. Raises IdentificationError (one line) for too few points or a singular
    free set.
    """
    problem, x = _prepare(curves, geometry, model, free)
    x = _solve(problem, x)
    if np.any(problem.f_var > 0):
        problem.reweight(x)
        x = _solve(problem, x)
    runaway = [n for n, xi in zip(problem.free, x, strict=True) if abs(xi) >= LOG_LIMIT]
    if runaway:
        fixed = [n for n in PARAMETERS if n not in problem.free and n != "k"]
        raise IdentificationError(
            f"the fit ran {', '.join(runaway)} off to 0 or infinity: the model cannot explain these curves"
            + (f" with {', '.join(fixed)} fixed; free more parameters" if fixed else "")
        )
    jac = problem.jacobian(x)
    _refuse_singular(jac, problem.free, "at the solution")
    return _result(problem, curves, x, jac)


ASSUMED_REL_STD = 0.01
"""Relative std given to the points of a curve that came without stds (another analyser's FRF): only their
equal relative weight matters, ``fit_curves_from_scatter`` takes the scale from the residuals."""


def fit_curves_from_scatter(
    curves: Sequence[MeasuredCurve],
    geometry: RigGeometry = DEFAULT_GEOMETRY,
    *,
    model: str = "physical",
    free: Sequence[str] | None = None,
) -> FitResult:
    """``fit_curves`` for curves without per-point stds: equal relative weights (ASSUMED_REL_STD), then the
    stds scaled so that chi2/dof = 1 and fitted again (same parameters, uncertainties from the scatter)."""
    first = fit_curves(curves, geometry, model=model, free=free)
    scale = math.sqrt(first.chi2_per_dof) if first.chi2_per_dof > 0 else 1.0
    scaled = [
        dataclasses.replace(c, mt1_std=c.mt1_std * scale, phase_std_deg=c.phase_std_deg * scale)
        for c in curves
    ]
    return fit_curves(scaled, geometry, model=model, free=free)


def check_experiment(
    frequencies_hz: Sequence[float] | np.ndarray,
    pressures_pa: Sequence[float],
    geometry: RigGeometry = DEFAULT_GEOMETRY,
    *,
    model: str = "physical",
    free: Sequence[str] | None = None,
) -> tuple[str, ...]:
    """Before measuring: refuse (IdentificationError) a planned experiment, one curve per pressure at these
    frequencies, whose free set the nominal rig's exact curves could not separate; return that free set."""
    curves = [model_curve(geometry, p, frequencies_hz, model=model) for p in pressures_pa]
    problem, _ = _prepare(curves, geometry, model, free)
    return problem.free


def _prepare(
    curves: Sequence[MeasuredCurve],
    geometry: RigGeometry,
    model: str,
    free: Sequence[str] | None,
) -> tuple[_Problem, np.ndarray]:
    """Check the input and the free set's identifiability at the start point; the problem and its start."""
    if model not in FIT_MODELS:
        raise IdentificationError(f"model must be one of {', '.join(FIT_MODELS)}, got {model!r}")
    if not curves:
        raise IdentificationError("no curve to fit")
    for i, curve in enumerate(curves):
        _check_curve(curve, curve.label or f"curve {i + 1}")
    names = default_free(curves) if free is None else check_free(free)
    problem = _problem(curves, geometry, model, names)
    if problem.f.size * 2 <= len(names):
        raise IdentificationError(f"too few points: {problem.f.size} for {len(names)} free parameters")
    x = np.log([problem.fixed[n] for n in names])
    if not any(crosses_resonance(c) for c in curves):  # no peak to start f1 from: the best of a grid
        x = _grid_start(problem, x)
    _refuse_singular(problem.jacobian(x), names, "at the start")
    return problem, x


GRID_FACTORS = {"natural_frequency_hz": np.geomspace(0.5, 3.0, 15), "zeta_a": np.geomspace(0.2, 5.0, 9)}
"""Start factors tried (all combinations) when no curve shows its resonance to start f1 from."""


def _grid_start(problem: _Problem, x0: np.ndarray) -> np.ndarray:
    """The start (log-parameters) of least cost over GRID_FACTORS of the free f1 and zeta_a."""
    axes = [GRID_FACTORS.get(name, np.ones(1)) for name in problem.free]
    best, best_cost = x0, math.inf
    for factors in itertools.product(*axes):
        x = x0 + np.log(np.array(factors))
        cost = float(np.sum(problem.residuals(x) ** 2))
        if cost < best_cost:
            best, best_cost = x, cost
    return best


def default_free(curves: Sequence[MeasuredCurve]) -> tuple[str, ...]:
    """DEFAULT_FREE for one pressure; JOINT_FREE when the operating pressures span JOINT_PRESSURE_RATIO."""
    pressures = [c.operating_pressure_pa for c in curves]
    return JOINT_FREE if max(pressures) >= JOINT_PRESSURE_RATIO * min(pressures) else DEFAULT_FREE


def check_free(free: Sequence[str]) -> tuple[str, ...]:
    """The free names in PARAMETERS order; IdentificationError unless distinct names out of PARAMETERS."""
    names = tuple(free)
    unknown = [n for n in names if n not in PARAMETERS]
    if unknown or not names or len(set(names)) != len(names):
        raise IdentificationError(
            f"free parameters must be distinct names out of {', '.join(PARAMETERS)}, got {', '.join(names)}"
        )
    return tuple(n for n in PARAMETERS if n in names)


def _check_curve(curve: MeasuredCurve, label: str) -> None:
    if curve.size < MIN_POINTS:
        raise IdentificationError(
            f"{label}: too few points: {curve.size} usable (need at least {MIN_POINTS} with finite "
            "frequency_hz, mt1, phase_deg and mt1_std > 0)"
        )


def crosses_resonance(curve: MeasuredCurve) -> bool:
    """Whether a curve's largest Mt1 lies inside its band (not at its first or last frequency)."""
    i = int(np.argmax(curve.mt1))
    return 0 < i < curve.size - 1


def _problem(
    curves: Sequence[MeasuredCurve], geometry: RigGeometry, model: str, free: tuple[str, ...]
) -> _Problem:
    p_ref = curves[0].operating_pressure_pa
    start = rig_parameters(geometry, p_ref)
    crossing = [c for c in curves if crosses_resonance(c)]
    if "natural_frequency_hz" in free and crossing:  # fixed parameters stay nominal
        start["natural_frequency_hz"] *= _peak_frequency_ratio(crossing[0], geometry, model)
    if "system_damping_ratio" in free and start["system_damping_ratio"] <= 0.0:
        start["system_damping_ratio"] = 0.05  # log-parameter: start off zero
    stack = {
        name: np.concatenate([getattr(c, name) for c in curves])
        for name in ("frequency_hz", "pressure_pa", "mt1", "phase_deg", "mt1_std", "phase_std_deg")
    }
    f_std = np.concatenate([c.frequency_std_hz for c in curves])
    return _Problem(
        geometry=geometry,
        model=model,
        free=free,
        reference_pressure_pa=p_ref,
        fixed=start,
        f=stack["frequency_hz"],
        p=stack["pressure_pa"],
        factor=np.concatenate([c.spring_factors for c in curves]),
        mt1=stack["mt1"],
        phase_rad=np.radians(stack["phase_deg"]),
        mt1_var=stack["mt1_std"] ** 2,
        phase_var=np.radians(stack["phase_std_deg"]) ** 2,
        f_var=f_std**2,
    )


def _peak_frequency_ratio(curve: MeasuredCurve, geometry: RigGeometry, model: str) -> float:
    """Measured peak frequency over the nominal model's at the curve's pressure (the start for f1)."""
    measured = float(curve.frequency_hz[np.argmax(curve.mt1)])
    return measured / peak_frequency_hz(geometry, curve.operating_pressure_pa, model)


def _solve(problem: _Problem, x0: np.ndarray) -> np.ndarray:
    """Levenberg-Marquardt from x0; if the misfit stays significant, the best of a few other starts."""
    best = least_squares(problem.residuals, x0, method="lm", xtol=1e-12, ftol=1e-12)
    if _p_value(2.0 * best.cost, problem.f.size * 2 - x0.size) >= MISFIT_P_VALUE:
        return np.asarray(best.x, dtype=float)
    for shift in _restarts(problem.free):
        trial = least_squares(problem.residuals, x0 + shift, method="lm", xtol=1e-12, ftol=1e-12)
        if trial.cost < best.cost:
            best = trial
    return np.asarray(best.x, dtype=float)


def _restarts(free: tuple[str, ...]) -> list[np.ndarray]:
    """Log-space offsets of the other starts: f1 x0.8 / x1.25, the damping ratios x0.5 / x2."""
    offsets = []
    for name, factors in (("natural_frequency_hz", (0.8, 1.25)), ("system_damping_ratio", (0.5, 2.0))):
        for factor in factors if name in free else ():
            offsets.append(np.array([math.log(factor) if n == name else 0.0 for n in free]))
    if "zeta_a" in free:
        for factor in (0.5, 2.0):
            offsets.append(np.array([math.log(factor) if n == "zeta_a" else 0.0 for n in free]))
    return offsets


def _central_jacobian(
    fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, step: float = 1e-6
) -> np.ndarray:
    columns = []
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = step
        columns.append((fun(x + dx) - fun(x - dx)) / (2.0 * step))
    return np.column_stack(columns)


def identifiability(jacobian: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(1 - R^2 per free parameter, correlation matrix) from a whitened Jacobian, noise-level independent.

    R is a parameter's multiple correlation with the other free ones under the Fisher information J^T J;
    a column without sensitivity, or a numerically singular matrix, gives 1 - R^2 = 0.
    """
    norms = np.linalg.norm(jacobian, axis=0)
    n = norms.size
    if np.any(norms == 0.0) or not np.all(np.isfinite(jacobian)):
        return np.where(norms == 0.0, 0.0, 1.0), np.full((n, n), np.nan)
    fisher = (jacobian / norms).T @ (jacobian / norms)
    eig = np.linalg.eigvalsh(fisher)
    if eig[0] <= 1e-15 * eig[-1]:
        return np.zeros(n), np.full((n, n), np.nan)
    cov = np.linalg.inv(fisher)
    d = np.sqrt(np.diag(cov))
    return 1.0 / np.diag(cov), cov / np.outer(d, d)


def _refuse_singular(jacobian: np.ndarray, names: tuple[str, ...], where: str) -> None:
    one_minus_r2, _ = identifiability(jacobian)
    bad = [n for n, v in zip(names, one_minus_r2, strict=True) if v < SINGULAR_TOLERANCE]
    if not bad:
        return
    worst = float(one_minus_r2.min())
    together = ", ".join(bad)
    raise IdentificationError(
        f"singular fit ({where}): the data cannot separate {together} "
        f"(1 - R^2 = {worst:.1g} < {SINGULAR_TOLERANCE:g}, R = multiple correlation): free fewer of "
        f"them (default {', '.join(DEFAULT_FREE)}) or fit curves at several pressures jointly"
    )


def _p_value(chi2: float, dof: int) -> float:
    return float(chi2_distribution.sf(chi2, dof)) if dof > 0 else math.nan


def _result(problem: _Problem, curves: Sequence[MeasuredCurve], x: np.ndarray, jac: np.ndarray) -> FitResult:
    residuals = problem.residuals(x)
    chi2 = float(residuals @ residuals)
    dof = residuals.size - x.size
    p_value = _p_value(chi2, dof)
    cov = np.linalg.inv(jac.T @ jac)
    scaled = p_value < MISFIT_P_VALUE
    if scaled:
        cov = cov * (chi2 / dof)
    _, correlation = identifiability(jac)
    g = problem.geometry
    p_ref = problem.reference_pressure_pa
    nominal = rig_parameters(g, p_ref)

    def estimate(
        fun: Callable[[Mapping[str, float]], float], nominal_value: float, free: bool = False
    ) -> Estimate:
        value = fun(problem.values(x))
        grad = _central_jacobian(lambda y: np.array([fun(problem.values(y))]), x)[0]
        return Estimate(value, math.sqrt(max(float(grad @ cov @ grad), 0.0)), nominal_value, free)

    parameters = {name: estimate(_scaled(name), nominal[name], name in problem.free) for name in PARAMETERS}
    implied = _implied(problem, estimate)
    curve_fits = []
    offset = 0
    n_rows = problem.f.size
    for curve in curves:
        rows = slice(offset, offset + curve.size)
        offset += curve.size
        ratio = curve.operating_pressure_pa / p_ref
        props = damper.damper_properties(g, curve.operating_pressure_pa)
        curve_fits.append(
            CurveFit(
                curve=curve,
                pressure_pa=curve.operating_pressure_pa,
                k=estimate(_scaled("k", ratio), float(props.k)),
                zeta_a=estimate(_scaled("zeta_a", 1.0 / math.sqrt(ratio)), float(props.zeta_a)),
                frf=problem.frf_at(x, curve.frequency_hz, curve.pressure_pa, curve.spring_factors),
                mt1_residual=-residuals[rows],
                phase_residual=-residuals[n_rows + rows.start : n_rows + rows.stop],
            )
        )
    values = problem.values(x)
    return FitResult(
        model=problem.model,
        free=problem.free,
        reference_pressure_pa=p_ref,
        parameters=parameters,
        implied=implied,
        curves=curve_fits,
        chi2=chi2,
        dof=dof,
        p_value=p_value,
        covariance_scaled=scaled,
        correlation=correlation,
        nominal_geometry=g,
        geometry=identified_geometry(g, values, p_ref),
    )


def _scaled(name: str, factor: float = 1.0) -> Callable[[Mapping[str, float]], float]:
    """The parameter ``name`` times ``factor``, as a function of the parameter values."""
    return lambda v: v[name] * factor


def _implied(problem: _Problem, estimate: Callable[..., Estimate]) -> dict[str, Estimate]:
    """Physical quantities behind the parameters (m1, l_pipe, mu and the piston area taken as nominal)."""
    g = problem.geometry
    p_ref = problem.reference_pressure_pa
    k_a_geometry = _tank_spring_per_pa(g) * p_ref

    def spring_rate(v: Mapping[str, float]) -> float:
        return g.sprung_mass_kg * (2.0 * math.pi * v["natural_frequency_hz"]) ** 2

    def tank_spring(v: Mapping[str, float]) -> float:
        return v["k"] * spring_rate(v)

    def dashpot(v: Mapping[str, float]) -> float:
        return 2.0 * v["zeta_a"] * math.sqrt(tank_spring(v) * g.sprung_mass_kg)

    def pipe_diameter(v: Mapping[str, float]) -> float:
        return pipe_diameter_for_dashpot(g, dashpot(v))

    return {
        "spring_rate_n_per_m": estimate(spring_rate, g.spring_rate_n_per_m),
        "pipe_diameter_m": estimate(pipe_diameter, g.pipe_diameter_m),
        "tank_spring_n_per_m": estimate(tank_spring, k_a_geometry),
        "dashpot_n_s_per_m": estimate(dashpot, damper.dashpot_n_s_per_m(g)),
        "air_spring_ratio": estimate(lambda v: tank_spring(v) / k_a_geometry, 1.0),
    }


def pipe_diameter_for_dashpot(geometry: RigGeometry, dashpot_n_s_per_m: float) -> float:
    """Capillary diameter [m] that gives dashpot c_a = 2 s^2 / c_r with the geometry's pipe length and mu."""
    conductance = 2.0 * geometry.piston_area_m2**2 / dashpot_n_s_per_m
    return float(
        (conductance * 128.0 * geometry.air_viscosity_pa_s * geometry.pipe_length_m / math.pi) ** 0.25
    )


def identified_geometry(
    nominal: RigGeometry, values: Mapping[str, float], reference_pressure_pa: float
) -> RigGeometry:
    """The nominal geometry changed so that its design equations give the identified rig at every pressure.

    spring_rate_n_per_m = m1 (2 pi f1)^2, system_damping_ratio = zeta1, pipe_diameter_m = the effective
    capillary diameter, and the air-spring ratio (identified k_a over the geometry's) as an effective
    cylinder air column height h_p / ratio: that scales the tank and cylinder springs together and leaves the
    dashpot alone, as a different polytropic index would (the FRF sees only k_a, K_c = Nt k_a and c_a).
    """
    k1 = nominal.sprung_mass_kg * (2.0 * math.pi * values["natural_frequency_hz"]) ** 2
    k_a = values["k"] * k1
    ratio = k_a / (_tank_spring_per_pa(nominal) * reference_pressure_pa)
    c_a = 2.0 * values["zeta_a"] * math.sqrt(k_a * nominal.sprung_mass_kg)
    return nominal.replace(
        spring_rate_n_per_m=k1,
        system_damping_ratio=values["system_damping_ratio"],
        pipe_diameter_m=pipe_diameter_for_dashpot(nominal, c_a),
        cylinder_height_m=nominal.cylinder_height_m / ratio,
    )


# ---- findings --------------------------------------------------------------------------------------------
def _findings(result: FitResult) -> list[str]:
    g = result.nominal_geometry
    par, imp = result.parameters, result.implied
    lines = []
    f1 = par["natural_frequency_hz"]
    if f1.differs_from_nominal():
        rate = imp["spring_rate_n_per_m"]
        lines.append(
            f"natural frequency f1 = {f1.value:.4g} +/- {f1.std:.2g} Hz is {_percent(f1)} nominal "
            f"({f1.nominal:.4g} Hz): with m1 = {g.sprung_mass_kg:g} kg the spring rate is "
            f"{rate.value:.5g} +/- {rate.std:.2g} N/m, not {rate.nominal:g} N/m"
        )
    fitted, nominal = _peak_shift(result)
    if abs(fitted / nominal - 1.0) > SHIFT_MIN_REL:
        lines.append(
            f"the resonance (peak of the fitted model at {result.reference_pressure_pa:.6g} Pa) is at "
            f"{fitted:.4g} Hz, {100 * abs(fitted / nominal - 1):.1f} % "
            f"{'above' if fitted > nominal else 'below'} the nominal model's {nominal:.4g} Hz"
        )
    z1 = par["system_damping_ratio"]
    if z1.free and z1.differs_from_nominal():
        lines.append(
            f"system damping zeta1 = {z1.value:.4g} +/- {z1.std:.2g} is {_percent(z1)} nominal "
            f"({z1.nominal:g})"
        )
    d = imp["pipe_diameter_m"]
    if par["zeta_a"].free and d.differs_from_nominal():
        lines.append(
            f"the capillary acts as d_pipe = {1e3 * d.value:.4g} +/- {1e3 * d.std:.2g} mm over l_pipe = "
            f"{g.pipe_length_m:g} m (nominal {1e3 * d.nominal:g} mm): zeta_a = {par['zeta_a'].value:.4g} "
            f"at {result.reference_pressure_pa:.6g} Pa, {_percent(par['zeta_a'])} nominal"
        )
    ratio = imp["air_spring_ratio"]
    if par["k"].free and ratio.differs_from_nominal():
        lines.append(
            f"the air spring is {ratio.value:.4g} +/- {ratio.std:.2g} times the geometry's "
            f"(k_a = {imp['tank_spring_n_per_m'].value:.4g} N/m at {result.reference_pressure_pa:.6g} Pa)"
        )
    flanks = [
        c.curve.label or f"{c.pressure_pa:.6g} Pa" for c in result.curves if not crosses_resonance(c.curve)
    ]
    every = len(flanks) == len(result.curves)
    if flanks:
        lines.append(
            f"{'no curve crosses' if every else ', '.join(flanks) + ': does not cross'} its resonance: "
            "fitted on the flank (Mt1 largest at a band edge), the intervals say what that pins down"
        )
    if result.covariance_scaled:
        lines.append(
            f"chi2/dof = {result.chi2_per_dof:.3g} (p = {result.p_value:.2g}): the model does not explain "
            "the data within their stds; the uncertainties are scaled by sqrt(chi2/dof)"
        )
    if not lines:
        lines.append("the rig agrees with the nominal geometry within the uncertainties")
    return lines


def _percent(e: Estimate) -> str:
    change = e.change_from_nominal
    return f"{100 * abs(change):.1f} % {'above' if change > 0 else 'below'}"


def _peak_shift(result: FitResult) -> tuple[float, float]:
    """(peak frequency of the fitted model, of the nominal model) at the reference pressure [Hz]."""
    return (
        peak_frequency_hz(result.geometry, result.reference_pressure_pa, result.model),
        peak_frequency_hz(result.nominal_geometry, result.reference_pressure_pa, result.model),
    )


def peak_frequency_hz(geometry: RigGeometry, pressure_pa: float, model: str = "physical") -> float:
    """Frequency [Hz] of the model's Mt1 peak for a rig geometry at an absolute pressure."""
    props = damper.damper_properties(geometry, pressure_pa)
    nt = geometry.tank_volume_ratio if model == "physical" else None
    _, lam = optima.peak_transmissibility(
        float(props.k), float(props.zeta_a), geometry.system_damping_ratio, model=model, tank_volume_ratio=nt
    )
    return lam * geometry.natural_frequency_hz
