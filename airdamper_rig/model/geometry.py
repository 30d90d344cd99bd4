"""Rig geometry and material constants (SI units), with validation.

The field names are the ROS parameter names shared by every node under ``/**`` in config/rig.yaml.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from airdamper_rig.parameters import ParameterSpec, ParameterTable

ATMOSPHERIC_PRESSURE_PA = 101325.0
GAS_CONSTANT_AIR_J_PER_KG_K = 287.05
DEFAULT_AIR_TEMPERATURE_K = 293.15


def check_finite(name: str, value: Any) -> np.ndarray:
    """Return ``value`` as a float array; raise ValueError naming ``name`` if any element is NaN/inf."""
    arr = np.asarray(value, dtype=float)
    if not np.isfinite(arr).all():  # the method, not np.all: this runs per model evaluation
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


def check_positive(name: str, value: Any) -> np.ndarray:
    """Return ``value`` as a float array; raise ValueError naming ``name`` unless every element is > 0."""
    arr = check_finite(name, value)
    if (arr <= 0.0).any():
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return arr


def check_non_negative(name: str, value: Any) -> np.ndarray:
    """Return ``value`` as a float array; raise ValueError naming ``name`` unless every element is >= 0."""
    arr = check_finite(name, value)
    if (arr < 0.0).any():
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return arr


GEOMETRY_PARAMETERS = ParameterTable(
    ParameterSpec(name, description, minimum, maximum, read_only=True)
    for name, description, minimum, maximum in (
        ("sprung_mass_kg", "sprung mass m1 [kg]", 0.01, 1000.0),
        ("spring_rate_n_per_m", "suspension spring rate k1 [N/m]", 1.0, 1.0e7),
        ("system_damping_ratio", "system (structural) damping ratio zeta1 [-]", 0.0, 2.0),
        ("cylinder_bore_m", "air cylinder bore d_c [m]", 1.0e-3, 1.0),
        ("piston_diameter_m", "piston diameter d_p [m]", 1.0e-3, 1.0),
        ("rod_diameter_m", "piston rod diameter d_r [m]", 0.0, 1.0),
        ("cylinder_height_m", "cylinder air column height per side h_p [m]", 1.0e-4, 1.0),
        ("pipe_diameter_m", "capillary pipe inner diameter d_pipe [m]", 1.0e-5, 0.1),
        ("pipe_length_m", "capillary pipe length l_pipe [m]", 1.0e-3, 100.0),
        ("tank_volume_ratio", "tank to cylinder volume ratio Nt = v_t / v_c [-]", 0.01, 1.0e5),
        ("polytropic_index", "polytropic index of the air n [-]", 1.0, 1.67),
        ("air_viscosity_pa_s", "dynamic viscosity of air mu [Pa s]", 1.0e-6, 1.0e-3),
    )
)
"""The shared rig geometry under ``/**``: hardware constants, read-only on every node."""


@dataclass(frozen=True)
class RigGeometry:
    """Geometry of the rig and damper, SI units. Defaults: the paper's rig with the reachable pipe.

    d_pipe = 2.85 mm, l_pipe = 3 m and Nt = 60 put the paper's highlighted point (k = 0.4,
    zeta_a = 0.33) at pi = 2 bar absolute (docs/physics.md).
    """

    sprung_mass_kg: float = 4.0
    spring_rate_n_per_m: float = 970.0
    system_damping_ratio: float = 0.133
    cylinder_bore_m: float = 0.030
    piston_diameter_m: float = 0.02985
    rod_diameter_m: float = 0.010
    cylinder_height_m: float = 0.015
    pipe_diameter_m: float = 0.00285
    pipe_length_m: float = 3.0
    tank_volume_ratio: float = 60.0
    polytropic_index: float = 1.4
    air_viscosity_pa_s: float = 1.81e-5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            spec = GEOMETRY_PARAMETERS[f.name]
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{f.name} must be a finite number, got {value!r}")
            if f.name == "system_damping_ratio" or f.name == "rod_diameter_m":
                check_non_negative(f.name, value)
            else:
                check_positive(f.name, value)
            assert isinstance(spec.maximum, float) and spec.minimum is not None
            if not spec.minimum <= value <= spec.maximum:
                raise ValueError(
                    f"{f.name} = {value!r} is outside its physical range [{spec.minimum}, {spec.maximum}]"
                )
        if self.piston_diameter_m > self.cylinder_bore_m:
            raise ValueError(
                f"piston_diameter_m ({self.piston_diameter_m}) must not exceed cylinder_bore_m "
                f"({self.cylinder_bore_m})"
            )
        if self.rod_diameter_m >= self.piston_diameter_m:
            raise ValueError(
                f"rod_diameter_m ({self.rod_diameter_m}) must be smaller than piston_diameter_m "
                f"({self.piston_diameter_m})"
            )

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> RigGeometry:
        """Build from a mapping (e.g. ROS parameters); unknown keys are ignored, missing keys default."""
        known = {f.name for f in fields(cls)}
        return cls(**{k: float(v) for k, v in values.items() if k in known})

    def as_dict(self) -> dict[str, float]:
        """Field name -> value, in the order of the dataclass."""
        return asdict(self)

    def replace(self, **changes: float) -> RigGeometry:
        """A copy with some fields changed (validated again)."""
        return RigGeometry(**{**self.as_dict(), **changes})

    @property
    def natural_frequency_rad_s(self) -> float:
        """w1 = sqrt(k1 / m1) [rad/s]."""
        return math.sqrt(self.spring_rate_n_per_m / self.sprung_mass_kg)

    @property
    def natural_frequency_hz(self) -> float:
        """f1 = w1 / 2 pi [Hz]."""
        return self.natural_frequency_rad_s / (2.0 * math.pi)

    @property
    def system_damping_n_s_per_m(self) -> float:
        """c1 = 2 zeta1 sqrt(k1 m1) [N s/m]."""
        return 2.0 * self.system_damping_ratio * math.sqrt(self.spring_rate_n_per_m * self.sprung_mass_kg)

    @property
    def piston_area_m2(self) -> float:
        """Annular piston area s = pi/4 (d_p^2 - d_r^2) [m^2] (paper eq 3)."""
        return math.pi / 4.0 * (self.piston_diameter_m**2 - self.rod_diameter_m**2)

    @property
    def cylinder_volume_m3(self) -> float:
        """Air volume of one cylinder side v_c = s h_p [m^3] (paper eq 3)."""
        return self.piston_area_m2 * self.cylinder_height_m

    @property
    def tank_volume_m3(self) -> float:
        """Volume of one tank v_t = Nt v_c [m^3] (paper eq 1)."""
        return self.tank_volume_ratio * self.cylinder_volume_m3

    @property
    def capillary_conductance_m3_per_pa_s(self) -> float:
        """Hagen-Poiseuille conductance c_r = pi d^4 / (128 mu l) [m^3/(s Pa)] (paper eq 7)."""
        return math.pi * self.pipe_diameter_m**4 / (128.0 * self.air_viscosity_pa_s * self.pipe_length_m)

    def frequency_ratio(self, frequency_hz: Any) -> np.ndarray:
        """lambda = w / w1 for excitation frequency in Hz."""
        return 2.0 * math.pi * np.asarray(frequency_hz, dtype=float) / self.natural_frequency_rad_s

    def frequency_hz(self, frequency_ratio: Any) -> np.ndarray:
        """Excitation frequency [Hz] for a frequency ratio lambda."""
        return np.asarray(frequency_ratio, dtype=float) * self.natural_frequency_hz


def geometry_from_params_file(path: str | Path, node_name: str | None = None) -> RigGeometry:
    """RigGeometry from a ROS 2 parameter file: the ``/**`` section, then ``node_name``'s section if given.

    Raises ValueError naming the file (unreadable, not YAML, or a bad geometry value).
    """
    import yaml

    file = Path(path)
    try:
        data = yaml.safe_load(file.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"cannot read parameter file {file}: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"parameter file {file} is not a mapping of node sections")
    values: dict[str, Any] = {}
    for section in ["/**", *([node_name] if node_name else [])]:
        params = (data.get(section) or {}).get("ros__parameters") or {}
        values.update(params)
    try:
        return RigGeometry.from_mapping(values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"parameter file {file}: {exc}") from exc


DEFAULT_GEOMETRY = RigGeometry()
