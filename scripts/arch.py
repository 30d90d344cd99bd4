"""Architecture measures of the package, recomputed from its source (``make arch``; no import is executed).

- import cycles: strongly connected sets of airdamper_rig modules (every import counts, lazy ones too);
- rclpy imports outside the places allowed to make them (nodes/, bringup/, cli/, rosclient.py);
- private rclpy attributes outside the adapter module nodes/rclpy_adapter.py, in modules that import rclpy:
  ``obj._name`` on another object, or ``self._name`` where ``_name`` is one of rclpy's own private attributes
  (read from the installed rclpy's source) that the module does not define itself, or an import of a
  private rclpy module;
- imports up the layer order (:data:`LAYERS`, written down here only): a module imports from its own layer
  or a lower one; a top-level package or module in no layer counts too;
- docs/architecture.md's layer table, between its ``make arch`` markers, is the one this script renders from
  :data:`LAYERS` (``--write-docs`` writes it).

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

# The layers, top to bottom: (top-level packages and modules of airdamper_rig, what they hold). A module may
# import from its own layer and the ones below it, never from one above.
LAYERS: tuple[tuple[tuple[str, ...], str], ...] = (
    (("cli/",), "the airdamper command: options parsed, calls made (rclpy, lazily)"),
    (("experiment/",), "the sweep engine on a live graph, through rosclient"),
    (("bringup/", "rosclient.py"), "the graph started and supervised; a foreign client (rclpy, lazily)"),
    (("nodes/",), "one thin rclpy node per executable: declare, subscribe, publish, delegate (rclpy)"),
    (
        ("bag/", "sim/", "view/", "commissioning/", "report/", "runfolder.py"),
        "bags and replay, the sim loop, the live views, commissioning, figures, run folders",
    ),
    (("estimation/",), "the Mt1 pipeline, its inputs, dwell policy, sweep plans, identification fits"),
    (("control/", "devices/"), "PID, pressure loop and its safety; serial protocol, driver, emulators"),
    (("model/",), "physics: damper, FRFs, optima, plant ODE, sensors"),
    (
        ("contract.py", "parameters.py", "cdr.py", "net/"),
        "names, types, QoS, stamps; parameter tables; CDR; DDS setup",
    ),
)
DOC = Path("docs") / "architecture.md"
DOC_BEGIN = "<!-- make arch: layers (scripts/arch.py --write-docs) -->"
DOC_END = "<!-- /make arch -->"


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


def layer_of(name: str) -> int | None:
    """The index in :data:`LAYERS` (0 = top) of a module's top-level package or module; None outside."""
    top = name.split(".")[0]
    return next(
        (
            i
            for i, (members, _) in enumerate(LAYERS)
            if top in {m.rstrip("/").removesuffix(".py") for m in members}
        ),
        None,
    )


def imports_up(modules: dict[str, Module]) -> tuple[list[tuple[str, str]], list[str]]:
    """(importer, imported) pairs that go up the layer order, and the modules in no layer."""
    up = []
    unplaced = sorted(m for m in modules if m != "__init__" and layer_of(m) is None)
    for module in modules.values():
        here = layer_of(module.name)
        for target in sorted(module.imports):
            there = layer_of(target)
            if here is not None and there is not None and there < here:
                up.append((module.name, target))
    return up, unplaced


def layer_table() -> str:
    """The layer table of docs/architecture.md, rendered from :data:`LAYERS`."""
    lines = ["| layer (top to bottom) | holds |", "|---|---|"]
    for members, holds in LAYERS:
        lines.append(f"| {'  '.join(f'`{m}`' for m in members)} | {holds} |")
    return "\n".join(lines)


def docs_problem(root: Path) -> str:
    """'' when the doc's layer table is the rendered one (or the root has no such doc), else what is wrong."""
    path = root / DOC
    if not path.is_file():
        return ""
    text = path.read_text(encoding="utf-8")
    if DOC_BEGIN not in text or DOC_END not in text:
        return f"{DOC} has no layer table between {DOC_BEGIN!r} and {DOC_END!r}"
    inside = text.split(DOC_BEGIN, 1)[1].split(DOC_END, 1)[0].strip()
    if inside != layer_table():
        return f"{DOC}'s layer table differs from scripts/arch.py LAYERS (run scripts/arch.py --write-docs)"
    return ""


def write_docs(root: Path) -> None:
    path = root / DOC
    text = path.read_text(encoding="utf-8")
    head, rest = text.split(DOC_BEGIN, 1)
    tail = rest.split(DOC_END, 1)[1]
    path.write_text(f"{head}{DOC_BEGIN}\n{layer_table()}\n{DOC_END}{tail}", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1])
    parser.add_argument("--report", action="store_true", help="print the counts, exit 0 whatever they are")
    parser.add_argument("--write-docs", action="store_true", help="write docs/architecture.md's layer table")
    args = parser.parse_args(argv)
    if args.write_docs:
        write_docs(args.root)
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
    up, unplaced = imports_up(modules)
    for importer, imported in up:
        print(f"import up the layer order: {importer} -> {imported}")
    for name in unplaced:
        print(f"module in no layer (scripts/arch.py LAYERS): {name}")
    doc = docs_problem(args.root)
    if doc:
        print(doc)
    n_private = sum(len(uses) for uses in private.values())
    print(
        f"import cycles: {len(cycles)}; modules importing rclpy outside the allowed layers: "
        f"{len(rclpy_outside)}; private-attribute uses outside the adapter (in rclpy modules): {n_private}; "
        f"imports up the layer order: {len(up)}; modules in no layer: {len(unplaced)}; "
        f"layer table of docs/architecture.md: {'differs' if doc else 'as LAYERS'}"
    )
    broken = cycles or rclpy_outside or n_private or up or unplaced or doc
    return 0 if args.report or not broken else 1


if __name__ == "__main__":
    raise SystemExit(main())
