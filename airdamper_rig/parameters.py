"""Declarative ROS parameters for the pure config dataclasses (no ROS here).

A :class:`ParameterSpec` is one ROS parameter: its name, description, range, whether it is read-only, and the
config field(s) it sets (dotted paths into nested dataclasses). A :class:`ParameterTable` holds the specs of
one config dataclass and lives next to it (e.g. ``model.plant.PLANT_PARAMETERS`` beside ``PlantConfig``).
Defaults are read from a config instance, so each default lives in the dataclass only; ``build`` writes
values back through ``dataclasses.replace``, so the dataclass's own validation decides what is acceptable.
A node declares a table with one call, ``nodes.node_parameters.declare_parameters``, and gets the typed config
back.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

C = TypeVar("C")
ParameterValue = bool | int | float | str | list[str]
"""What a ROS parameter of these tables holds."""


@dataclass(frozen=True)
class ParameterSpec:
    """One ROS parameter. ``fields`` are the config paths it sets (default: its own name).

    ``maximum`` may name another parameter of the same table, whose value is then the upper bound (e.g.
    ``excitation_hz`` up to ``max_excitation_hz``). A parameter that is not read-only is dynamic: the node
    applies a new value while it runs.
    """

    name: str
    description: str
    minimum: float | None = None
    maximum: float | str | None = None
    read_only: bool = False
    fields: tuple[str, ...] = ()

    @property
    def paths(self) -> tuple[str, ...]:
        return self.fields or (self.name,)

    @property
    def dynamic(self) -> bool:
        return not self.read_only


class ParameterTable(Mapping[str, ParameterSpec]):
    """The specs of one config dataclass, by parameter name, in declaration order."""

    def __init__(self, specs: Iterable[ParameterSpec]) -> None:
        self._specs: dict[str, ParameterSpec] = {}
        for spec in specs:
            if spec.name in self._specs:
                raise ValueError(f"parameter {spec.name!r} is specified twice")
            self._specs[spec.name] = spec

    def __getitem__(self, name: str) -> ParameterSpec:
        return self._specs[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._specs)

    def __len__(self) -> int:
        return len(self._specs)

    def __add__(self, other: ParameterTable) -> ParameterTable:
        return ParameterTable([*self.values(), *other.values()])

    def mapped(
        self,
        name: Callable[[str], str] = lambda n: n,
        fields: Callable[[str], tuple[str, ...]] | None = None,
        *,
        read_only: bool | None = None,
    ) -> ParameterTable:
        """The same specs with names renamed and paths re-rooted (e.g. a nested config's table)."""

        def one(spec: ParameterSpec) -> ParameterSpec:
            paths = spec.paths if fields is None else tuple(p for path in spec.paths for p in fields(path))
            return dataclasses.replace(
                spec,
                name=name(spec.name),
                fields=paths,
                read_only=spec.read_only if read_only is None else read_only,
            )

        return ParameterTable(one(spec) for spec in self.values())

    def nested(self, field: str, *, read_only: bool | None = None) -> ParameterTable:
        """This table as part of a larger config, whose field ``field`` holds this table's config."""
        return self.mapped(fields=lambda path: (f"{field}.{path}",), read_only=read_only)

    def select(self, *names: str) -> ParameterTable:
        return ParameterTable(self[n] for n in names)

    def without(self, *names: str) -> ParameterTable:
        return ParameterTable(s for s in self.values() if s.name not in names)

    def values_of(self, config: object) -> dict[str, ParameterValue]:
        """Parameter name -> its value in ``config`` (the first path of each spec)."""
        return {spec.name: get_path(config, spec.paths[0]) for spec in self.values()}

    def build(self, config: C, values: Mapping[str, ParameterValue]) -> C:
        """``config`` with the given parameters (by name; others ignored) written to their fields.

        Raises the dataclasses' ValueError (or TypeError) when the result is invalid.
        """
        changes: dict[str, ParameterValue] = {}
        for name, value in values.items():
            spec = self._specs.get(name)
            if spec is not None:
                changes.update(dict.fromkeys(spec.paths, value))
        return replace_paths(config, changes)


def get_path(config: object, path: str) -> Any:
    """The value at a dotted path (``plant.geometry.sprung_mass_kg``)."""
    value = config
    for part in path.split("."):
        value = getattr(value, part)
    return value


def replace_paths(config: C, changes: Mapping[str, object]) -> C:
    """A copy of a (nested) dataclass with the values at dotted paths replaced, each level validated once."""
    if not changes:
        return config
    direct: dict[str, object] = {}
    nested: dict[str, dict[str, object]] = {}
    for path, value in changes.items():
        head, _, rest = path.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            direct[head] = value
    for head, sub in nested.items():
        direct[head] = replace_paths(getattr(config, head), sub)
    return dataclasses.replace(config, **direct)  # type: ignore[type-var]
