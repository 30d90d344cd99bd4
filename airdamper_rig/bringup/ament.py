"""Resolve executables and shared files as ``ros2 run`` / ``ros2 launch`` do, without the ros2 CLI.

Order for an executable: the ament index (each prefix of ``AMENT_PREFIX_PATH``, colcon layout
``<prefix>/lib/<package>/<exe>``), then the console script installed next to this Python (the venv's bin/),
then the package's declared entry points (run through this interpreter).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

PACKAGE = "airdamper_rig"
REPO_ROOT = Path(__file__).resolve().parents[2]


class ExecutableNotFoundError(LookupError):
    """No executable of that name in the ament index or the installed entry points."""


@dataclass(frozen=True)
class ResolvedExecutable:
    """A command line prefix for an executable and what the child's environment needs on top of ours."""

    argv: tuple[str, ...]
    source: str  # "ament:<prefix>" | "venv" | "entry-point"
    env: dict[str, str] = field(default_factory=dict)

    def environment(self, base: dict[str, str] | None = None) -> dict[str, str]:
        """``base`` (default: os.environ) plus this executable's additions (PYTHONPATH first)."""
        env = dict(os.environ if base is None else base)
        for key, value in self.env.items():
            env[key] = value if not env.get(key) else f"{value}{os.pathsep}{env[key]}"
        return env


def ament_prefixes(environ: dict[str, str] | None = None) -> list[Path]:
    """The prefixes of ``AMENT_PREFIX_PATH`` in search order (empty entries dropped)."""
    raw = (os.environ if environ is None else environ).get("AMENT_PREFIX_PATH", "")
    return [Path(p) for p in raw.split(os.pathsep) if p]


def _site_packages(prefix: Path) -> list[str]:
    """The Python package directories of an install prefix (what sourcing its setup.bash would add)."""
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    candidates = [
        prefix / "lib" / version / "site-packages",
        prefix / "local" / "lib" / version / "dist-packages",
    ]
    return [str(p) for p in candidates if p.is_dir()]


def package_executables(package: str = PACKAGE, environ: dict[str, str] | None = None) -> dict[str, Path]:
    """Executables of ``package`` in the ament index: name -> path (first prefix wins)."""
    found: dict[str, Path] = {}
    for prefix in ament_prefixes(environ):
        lib = prefix / "lib" / package
        if lib.is_dir():
            for path in sorted(lib.iterdir()):
                if path.is_file() and os.access(path, os.X_OK):
                    found.setdefault(path.name, path)
    return found


def entry_point_executables(package: str = PACKAGE) -> dict[str, str]:
    """Console scripts declared by the installed distribution: name -> 'module:function'."""
    try:
        dist = metadata.distribution(package)
    except metadata.PackageNotFoundError:
        try:
            dist = metadata.distribution(package.replace("_", "-"))
        except metadata.PackageNotFoundError:
            return {}
    return {ep.name: ep.value for ep in dist.entry_points if ep.group == "console_scripts"}


def resolve_executable(
    executable: str, package: str = PACKAGE, environ: dict[str, str] | None = None
) -> ResolvedExecutable:
    """Find ``executable`` of ``package``; raise ExecutableNotFoundError listing what exists."""
    if not executable or "/" in executable:
        raise ExecutableNotFoundError(f"executable name must be a plain name, got {executable!r}")
    for prefix in ament_prefixes(environ):
        path = prefix / "lib" / package / executable
        if path.is_file() and os.access(path, os.X_OK):
            extra = os.pathsep.join(_site_packages(prefix))
            return ResolvedExecutable((str(path),), f"ament:{prefix}", {"PYTHONPATH": extra} if extra else {})
    entry_points = entry_point_executables(package)
    if executable in entry_points:
        script = Path(sys.executable).parent / executable
        if script.is_file() and os.access(script, os.X_OK):
            return ResolvedExecutable((str(script),), "venv")
        module, _, function = entry_points[executable].partition(":")
        code = f"import sys; from {module} import {function or 'main'} as m; sys.exit(m())"
        return ResolvedExecutable((sys.executable, "-c", code), "entry-point")
    known = sorted(set(package_executables(package, environ)) | set(entry_points))
    raise ExecutableNotFoundError(
        f"no executable {executable!r} in package {package!r} (known: {', '.join(known) or 'none'})"
    )


def share_directory(package: str = PACKAGE, environ: dict[str, str] | None = None) -> Path:
    """``<prefix>/share/<package>`` from the ament index, else the source checkout (editable install)."""
    for prefix in ament_prefixes(environ):
        share = prefix / "share" / package
        if (share / "config").is_dir():
            return share
    return REPO_ROOT


def config_file(name: str, environ: dict[str, str] | None = None) -> Path:
    """A file of the package's config/ directory (rig.yaml, sim.yaml)."""
    path = share_directory(environ=environ) / "config" / name
    if not path.is_file():
        raise FileNotFoundError(f"config file {name!r} not found (looked in {path.parent})")
    return path
