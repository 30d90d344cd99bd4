"""The airdamper_rig graph on a full ROS 2 install: ``ros2 launch airdamper_rig rig.launch.py [sim:=true]``.

The same graph as ``airdamper up``: one launch_ros Node per entry of ``graph_nodes(sim)``, with
config/rig.yaml (shared geometry under /**), with sim:=true config/sim.yaml, then params_file:=FILE if given.
Crashed nodes are respawned after RESPAWN_DELAY_S (launch does not bound the count; ``airdamper up`` does).

Arguments: ``sim`` (true|false, default false), ``params_file`` (extra ros2 params file, default none),
``device_dir`` (sim only: where sim_plant puts the board links, default from sim.yaml), ``view`` (true|false,
default false: add the Foxglove bridge, as ``airdamper up --view``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from airdamper_rig.bringup.graph import default_params_files, graph_nodes, sim_device_parameters

RESPAWN_DELAY_S = 2.0


def without_node_remap(extra_args: tuple[str, ...]) -> tuple[str, ...]:
    """The extra arguments without ``--ros-args -r __node:=...`` (launch_ros sets the name itself)."""
    out: list[str] = []
    skip = False
    for i, arg in enumerate(extra_args):
        if skip:
            skip = False
        elif arg == "-r" and i + 1 < len(extra_args) and extra_args[i + 1].startswith("__node:="):
            skip = True
        elif arg != "--ros-args":
            out.append(arg)
    return tuple(out)


def node_arguments(
    sim: bool, params_file: str = "", device_dir: str = "", view: bool = False
) -> list[dict[str, Any]]:
    """Keyword arguments of each launch_ros ``Node`` action, in start order (pure: no launch import)."""
    files: list[Any] = [str(p) for p in default_params_files(sim)]
    if params_file:
        files.append(params_file)
    devices = sim_device_parameters(Path(device_dir)) if sim and device_dir else {}
    actions = []
    for spec in graph_nodes(sim, view):
        parameters = [*files, *([devices[spec.name]] if spec.name in devices else [])]
        ros_arguments = list(without_node_remap(spec.extra_args))
        actions.append(
            {
                "package": "airdamper_rig",
                "executable": spec.executable,
                "name": spec.name,
                "parameters": parameters,
                "ros_arguments": ros_arguments,
                "output": "screen",
                "respawn": True,
                "respawn_delay": RESPAWN_DELAY_S,
            }
        )
    return actions


def _nodes(context: Any) -> list[Any]:
    from launch_ros.actions import Node

    sim, view = (
        context.perform_substitution(_config(name)).strip().lower() in ("true", "1", "yes")
        for name in ("sim", "view")
    )
    params_file = context.perform_substitution(_config("params_file"))
    device_dir = context.perform_substitution(_config("device_dir"))
    return [Node(**kwargs) for kwargs in node_arguments(sim, params_file, device_dir, view)]


def _config(name: str) -> Any:
    from launch.substitutions import LaunchConfiguration

    return LaunchConfiguration(name)


def generate_launch_description() -> Any:
    from launch import LaunchDescription  # noqa: I001 - ruff sees ./launch as first party
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "sim", default_value="false", description="simulated plant instead of hardware"
            ),
            DeclareLaunchArgument("params_file", default_value="", description="extra ros2 params file"),
            DeclareLaunchArgument("device_dir", default_value="", description="sim: board link folder"),
            DeclareLaunchArgument(
                "view", default_value="false", description="add the Foxglove bridge (127.0.0.1:8765)"
            ),
            OpaqueFunction(function=_nodes),
        ]
    )
