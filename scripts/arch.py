"""Architecture measures of the package, recomputed from its source (``make arch``; no import is executed).

- import cycles: strongly connected sets of airdamper_rig modules (every import counts, lazy ones too);
- rclpy imports outside the places allowed to make them (nodes/, bringup/, cli/, rosclient.py);
- private rclpy attributes outside the adapter module nodes/rclpy_adapter.py, in modules that import rclpy:
  ``obj._name`` on another object, or ``self._name`` where ``_name`` is one of rclpy's own private attributes
  (read from the installed rclpy's source) that the module does not define itself, or an import of a
  private rclpy module.

Prints each finding and the counts; exits 1 when any count is above zero (``--report`` always exits 0).
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

PACKAGE = "airdamper_rig"
RCLPY_ALLOWED = ("nodes.", "bringup.", "cli.", "rosclient")
ADAPTER = "nodes.rclpy_adapter"


@dataclass
class Module:
    name: str  # dotted, without the package prefix ("nodes.qos")
    path: Path
    imports: set[str] = field(default_factory=set)  # package modules it imports (dotted, no prefix)
    rclpy_lines: list[int] = field(default_factory=list)
    private_uses: list[tuple[int, str]] = field(default_factory=list)
    defines: set[str] = field(default_factory=set)  # private names it assigns on self/cls or defines


def _private_names_defined(tree: ast.AST) -> set[str]:
    """Private names a module defines: ``def _x``, ``class _X``, ``self._x = ...`` / ``cls._x = ...``."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef) and node.name.startswith(
            "_"
        ):
            names.add(node.name)
        elif (
            isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store) and node.attr.startswith("_")
        ):
            names.add(node.attr)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return {n for n in names if n.startswith("_") and not n.startswith("__")}


def rclpy_private_names() -> set[str]:
    """The private attributes and methods rclpy's own classes define (empty when rclpy is not installed)."""
    spec = importlib.util.find_spec("rclpy")
    if spec is None or not spec.submodule_search_locations:
        return set()
    names: set[str] = set()
    for location in spec.submodule_search_locations:
        for path in Path(location).rglob("*.py"):
            names |= _private_names_defined(ast.parse(path.read_text(encoding="utf-8"), str(path)))
    return names


def _modules(root: Path) -> dict[str, Module]:
    out = {}
    for path in sorted((root / PACKAGE).rglob("*.py")):
        parts = path.relative_to(root / PACKAGE).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts) or "__init__"
        out[name] = Module(name, path)
    return out


def _imported(node: ast.Import | ast.ImportFrom, module: Module) -> Iterator[str]:
    """Absolute dotted names an import statement names (a from-import: the module and module.name)."""
    if isinstance(node, ast.Import):
        yield from (alias.name for alias in node.names)
        return
    base = node.module or ""
    if node.level:
        package = module.name.split(".")
        if module.path.name != "__init__.py":
            package = package[:-1]
        package = package[: len(package) - node.level + 1]
        base = ".".join([PACKAGE, *package, *([base] if base else [])])
    yield base
    yield from (f"{base}.{alias.name}" for alias in node.names)


def _scan(module: Module, known: set[str], rclpy_private: set[str]) -> None:
    tree = ast.parse(module.path.read_text(encoding="utf-8"), str(module.path))
    module.defines = _private_names_defined(tree)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            for name in _imported(node, module):
                if name == "rclpy" or name.startswith("rclpy."):
                    module.rclpy_lines.append(node.lineno)
                    if any(part.startswith("_") for part in name.split(".")[1:]):
                        module.private_uses.append((node.lineno, name))
                if name.startswith(PACKAGE + "."):
                    target = name.removeprefix(PACKAGE + ".")
                    if target in known and target != module.name:
                        module.imports.add(target)
        elif (
            isinstance(node, ast.Attribute)
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
            and node.attr not in module.defines
        ):
            on_self = isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")
            if not on_self or node.attr in rclpy_private:
                module.private_uses.append((node.lineno, f"{ast.unparse(node.value)}.{node.attr}"))
    module.rclpy_lines = sorted(set(module.rclpy_lines))


def import_cycles(modules: dict[str, Module]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(name: str) -> None:
        index[name] = low[name] = len(index)
        stack.append(name)
        on_stack.add(name)
        for target in sorted(modules[name].imports):
            if target not in index:
                visit(target)
                low[name] = min(low[name], low[target])
            elif target in on_stack:
                low[name] = min(low[name], index[target])
        if low[name] == index[name]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == name:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    sys.setrecursionlimit(10000)
    for name in sorted(modules):
        if name not in index:
            visit(name)
    return cycles


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1])
    parser.add_argument("--report", action="store_true", help="print the counts, exit 0 whatever they are")
    args = parser.parse_args(argv)
    modules = _modules(args.root)
    rclpy_private = rclpy_private_names()
    if not rclpy_private:
        print("warning: rclpy not found; only private accesses on other objects are counted", file=sys.stderr)
    for module in modules.values():
        _scan(module, set(modules), rclpy_private)
    # a module that imports one of a package's names imports the package's __init__ too: already covered,
    # since `from airdamper_rig.x import y` yields both airdamper_rig.x and airdamper_rig.x.y
    cycles = import_cycles(modules)
    rclpy_outside = {
        m.name: m.rclpy_lines
        for m in modules.values()
        if m.rclpy_lines and not m.name.startswith(RCLPY_ALLOWED) and m.name != "rosclient"
    }
    private = {
        m.name: m.private_uses
        for m in modules.values()
        if m.name != ADAPTER and m.rclpy_lines and m.private_uses
    }
    for cycle in cycles:
        print(f"import cycle: {' <-> '.join(cycle)}")
    for name, lines in sorted(rclpy_outside.items()):
        print(f"rclpy imported outside nodes/, bringup/, cli/, rosclient.py: {name} (line {lines[0]})")
    for name, uses in sorted(private.items()):
        for line, what in uses:
            print(f"private attribute outside {ADAPTER}: {name}:{line} {what}")
    n_private = sum(len(uses) for uses in private.values())
    print(
        f"import cycles: {len(cycles)}; modules importing rclpy outside the allowed layers: "
        f"{len(rclpy_outside)}; private-attribute uses outside the adapter (in rclpy modules): {n_private}"
    )
    return 0 if args.report or not (cycles or rclpy_outside or n_private) else 1


if __name__ == "__main__":
    raise SystemExit(main())
