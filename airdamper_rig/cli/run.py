"""`airdamper run [--which] [airdamper_rig] <executable> [args ...]`: start one node, like ``ros2 run``.

The executable is resolved through the ament index (each prefix of AMENT_PREFIX_PATH, colcon layout
``<prefix>/lib/airdamper_rig/<exe>``), then the installed entry points; everything after it is passed through
verbatim. The node replaces this process (exec), so signals and the exit code are the node's own.
``--which`` prints where the executable was found and the command line instead of running it.
"""

from __future__ import annotations

import argparse
import os
import sys

USAGE = "usage: airdamper run [--which] [airdamper_rig] <executable> [args ...] [--ros-args ...]"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("rest", nargs=argparse.REMAINDER, help="[airdamper_rig] <executable> [args ...]")


def run(args: argparse.Namespace) -> int:
    return main(list(args.rest))


def main(argv: list[str]) -> int:
    """Resolve ``argv[0]`` (after an optional package name) and exec it with the remaining arguments."""
    from airdamper_rig.bringup.ament import (
        PACKAGE,
        ExecutableNotFoundError,
        entry_point_executables,
        package_executables,
        resolve_executable,
    )
    from airdamper_rig.net.isolation import ensure_dds_isolation

    which = argv[:1] == ["--which"]
    if which:
        argv = argv[1:]
    if argv[:1] == [PACKAGE]:
        argv = argv[1:]
    if not argv or argv[0] in ("-h", "--help"):
        names = sorted(set(package_executables()) | set(entry_point_executables()))
        print(f"{USAGE}\nexecutables: {', '.join(names) or 'none found'}", file=sys.stderr)
        return 0 if argv else 2
    try:
        resolved = resolve_executable(argv[0])
    except ExecutableNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from airdamper_rig.bringup.graph import node_name_of

    env = resolved.environment()
    ensure_dds_isolation(env, node=node_name_of(argv[0], argv[1:]))  # AIRDAMPER_NET: the node's TCP port
    command = [*resolved.argv, *argv[1:]]
    if which:
        print(f"{resolved.source}: {' '.join(command)}")
        return 0
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(command[0], command, env)
    return 127  # not reached
