"""`airdamper param list|get|set|describe|dump|load <node> ...`: like ``ros2 param``, over the standard
rcl_interfaces parameter services of a running node.

Values are parsed as YAML (``0.4`` double, ``4`` integer, ``[1.0, 2.0]`` double array, ``true`` bool); an
integer given for a double parameter is converted. ``dump``/``load`` use the ros2 param YAML format. A set the
node refuses prints the node's reason and exits 1; an unreachable node exits 1 too; usage errors exit 2.

``load`` is not atomic, like ``ros2 param load``: each parameter is set on its own, so some may be applied
while others are refused. ``load --atomic`` sends them in one set_parameters_atomically call: all or none.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from airdamper_rig.rosclient import RosClient


def add_arguments(parser: argparse.ArgumentParser) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the node (10)")
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = sub.add_parser("list", parents=[common], help="names of the node's parameters")
    p.add_argument("node")
    p.add_argument("--param-prefixes", nargs="*", default=[], help="only names with these prefixes")
    p = sub.add_parser("get", parents=[common], help="value of one parameter")
    p.add_argument("node")
    p.add_argument("name")
    p.add_argument("--hide-type", action="store_true", help="print only the value")
    p = sub.add_parser("set", parents=[common], help="set one parameter (value parsed as YAML)")
    p.add_argument("node")
    p.add_argument("name")
    p.add_argument("value")
    p = sub.add_parser(
        "describe", parents=[common], help="descriptor (type, description, range, read-only) of parameters"
    )
    p.add_argument("node")
    p.add_argument("names", nargs="+")
    p = sub.add_parser("dump", parents=[common], help="all parameters as a ros2 params YAML file")
    p.add_argument("node")
    p.add_argument("--output", type=Path, default=None, help="write to this file instead of stdout")
    p = sub.add_parser("load", parents=[common], help="set parameters from a ros2 params YAML file")
    p.add_argument("node")
    p.add_argument("file", type=Path)
    p.add_argument("--no-use-wildcard", action="store_true", help="ignore the /** section of the file")
    p.add_argument(
        "--atomic",
        action="store_true",
        help="set all parameters in one set_parameters_atomically call: all are applied or none "
        "(without it, like ros2 param load, each is set on its own and some may fail)",
    )


class ParamError(RuntimeError):
    """A failure to report as one line (exit 1)."""


def run(args: argparse.Namespace) -> int:
    if args.timeout <= 0:
        print("error: --timeout must be > 0", file=sys.stderr)
        return 2
    from airdamper_rig.net.isolation import ensure_dds_isolation
    from airdamper_rig.rosclient import RosClient

    ensure_dds_isolation()
    action = ACTIONS[args.action]
    if args.action == "load":  # a bad file is reported before waiting for the node
        from airdamper_rig.bringup.params import load_file_parameters

        try:
            load_file_parameters(args.file, args.node, use_wildcard=not args.no_use_wildcard)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
    with RosClient(f"airdamper_param_{os.getpid()}") as probe:
        try:
            _connect(probe, args.node, args.timeout)
            return action(probe, args)
        except (ParamError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1


def _client(probe: RosClient, node: str) -> Any:
    """The AsyncParameterClient of ``node`` ('name' and '/name' are the same node)."""
    return probe.parameter_client(f"/{node.lstrip('/')}")


def _connect(probe: RosClient, node: str, timeout_s: float) -> None:
    if not _client(probe, node).wait_for_services(timeout_s):
        raise ParamError(
            f"node {node!r} not found: its parameter services did not answer within {timeout_s:g} s"
        )


def _call(probe: RosClient, future: Any, what: str, timeout_s: float) -> Any:
    try:
        return probe.wait_for(future, timeout_s)
    except TimeoutError:
        raise ParamError(f"{what}: no answer within {timeout_s:g} s") from None


def _names(probe: RosClient, args: argparse.Namespace, prefixes: list[str] | None = None) -> list[str]:
    client = _client(probe, args.node)
    result = _call(probe, client.list_parameters(prefixes or None), "list_parameters", args.timeout)
    return sorted(result.result.names)


def _values(probe: RosClient, args: argparse.Namespace, names: list[str]) -> dict[str, Any]:
    client = _client(probe, args.node)
    result = _call(probe, client.get_parameters(names), "get_parameters", args.timeout)
    return dict(zip(names, result.values, strict=True))


def _types(probe: RosClient, args: argparse.Namespace, names: list[str]) -> dict[str, int]:
    """name -> ParameterType (NOT_SET for undeclared; rclpy answers nothing at all when one is undeclared)."""
    from rcl_interfaces.msg import ParameterType

    client = _client(probe, args.node)
    result = _call(probe, client.get_parameter_types(names), "get_parameter_types", args.timeout)
    if len(result.types) == len(names):
        return dict(zip(names, result.types, strict=True))
    if len(names) == 1:
        return {names[0]: ParameterType.PARAMETER_NOT_SET}
    return {name: _types(probe, args, [name])[name] for name in names}


def _require_declared(probe: RosClient, args: argparse.Namespace, names: list[str]) -> None:
    declared = set(_names(probe, args))
    missing = [n for n in names if n not in declared]
    if missing:
        raise ParamError(f"node {args.node!r} has no parameter {', '.join(missing)}")


def do_list(probe: RosClient, args: argparse.Namespace) -> int:
    for name in _names(probe, args, args.param_prefixes):
        print(f"  {name}")
    return 0


def do_get(probe: RosClient, args: argparse.Namespace) -> int:
    from airdamper_rig.bringup.params import format_get

    _require_declared(probe, args, [args.name])
    print(format_get(_values(probe, args, [args.name])[args.name], hide_type=args.hide_type))
    return 0


def _set(
    probe: RosClient, args: argparse.Namespace, values: dict[str, Any], atomic: bool = False
) -> list[str]:
    """Set ``values`` (name -> ParameterValue, widened to the node's types); the refusals, as lines.

    ``atomic``: one set_parameters_atomically call; a refusal then names the reason and that nothing was set.
    """
    from airdamper_rig.bringup.params import coerce, parameter_msg

    types = _types(probe, args, list(values))
    msgs = [parameter_msg(n, coerce(v, types[n])) for n, v in values.items()]
    client = _client(probe, args.node)
    if atomic:
        future = client.set_parameters_atomically(msgs)
        result = _call(probe, future, "set_parameters_atomically", args.timeout).result
        if result.successful:
            return []
        names = ", ".join(m.name for m in msgs)
        reason = result.reason or "refused by the node (no reason given)"
        return [f"Setting parameters {names} atomically failed, none was set: {reason}"]
    response = _call(probe, client.set_parameters(msgs), "set_parameters", args.timeout)
    return [
        f"Setting parameter {m.name} failed: {r.reason or 'refused by the node (no reason given)'}"
        for m, r in zip(msgs, response.results, strict=True)
        if not r.successful
    ]


def do_set(probe: RosClient, args: argparse.Namespace) -> int:
    from airdamper_rig.bringup.params import parse_value

    refused = _set(probe, args, {args.name: parse_value(args.value)})
    if refused:
        print(refused[0].replace(f"parameter {args.name} ", "parameter "), file=sys.stderr)
        return 1
    print("Set parameter successful")
    return 0


def do_describe(probe: RosClient, args: argparse.Namespace) -> int:
    from airdamper_rig.bringup.params import format_descriptor

    _require_declared(probe, args, list(args.names))
    client = _client(probe, args.node)
    result = _call(probe, client.describe_parameters(list(args.names)), "describe_parameters", args.timeout)
    print("\n".join(format_descriptor(d) for d in result.descriptors))
    return 0


def do_dump(probe: RosClient, args: argparse.Namespace) -> int:
    from airdamper_rig.bringup.params import dump_yaml

    text = dump_yaml(args.node, _values(probe, args, _names(probe, args)))
    if args.output is None:
        print(text, end="")
        return 0
    try:
        args.output.write_text(text)
    except OSError as exc:
        raise ParamError(f"cannot write {args.output}: {exc.strerror}") from None
    print(f"Saved parameters of {args.node} to {args.output}")
    return 0


def do_load(probe: RosClient, args: argparse.Namespace) -> int:
    """Set every parameter of the file that differs from the node's value; report each refusal.

    Names the node does not declare are refused when they are in the node's own section and skipped (with a
    note) when they come from ``/**``, which holds the parameters shared by all nodes. Not atomic unless
    ``--atomic`` (then an undeclared name of the node's own section refuses the whole load)."""
    from airdamper_rig.bringup.params import load_file_parameters, values_equal

    wanted = load_file_parameters(args.file, args.node, use_wildcard=not args.no_use_wildcard)
    try:
        own = set(load_file_parameters(args.file, args.node, use_wildcard=False))
    except ValueError:
        own = set()
    declared = set(_names(probe, args))
    undeclared = sorted(set(wanted) - declared)
    refused = [
        f"Setting parameter {n} failed: node {args.node!r} has no parameter {n}"
        for n in undeclared
        if n in own
    ]
    skipped = [n for n in undeclared if n not in own]
    if skipped:
        print(f"Skipped /** parameters {args.node} does not declare: {', '.join(skipped)}", file=sys.stderr)
    wanted = {n: v for n, v in wanted.items() if n in declared}
    current = _values(probe, args, list(wanted)) if wanted else {}
    changed = {n: v for n, v in wanted.items() if not values_equal(v, current[n])}
    if args.atomic and refused:
        refused.append(f"nothing was set (--atomic): {len(changed)} changed parameters left as they were")
        for line in refused:
            print(line, file=sys.stderr)
        print(f"Loaded 0 of {len(changed) + len(undeclared) - len(skipped)} changed parameters (atomic)")
        return 1
    refused += _set(probe, args, changed, atomic=args.atomic) if changed else []
    for line in refused:
        print(line, file=sys.stderr)
    if args.atomic:
        total = len(changed)
        print(f"Loaded {0 if refused else total} of {total} changed parameters atomically "
              f"({len(wanted) - len(changed)} unchanged)")  # fmt: skip
        return 1 if refused else 0
    print(
        f"Loaded {len(changed) + len(undeclared) - len(skipped) - len(refused)} of "
        f"{len(changed) + len(undeclared) - len(skipped)} changed parameters "
        f"({len(wanted) - len(changed)} unchanged)"
    )
    return 1 if refused else 0


ACTIONS = {
    "list": do_list,
    "get": do_get,
    "set": do_set,
    "describe": do_describe,
    "dump": do_dump,
    "load": do_load,
}
