"""`airdamper calibrate lvdt NODE | pressure`: guided host-side calibration into one calibration file.

lvdt NODE: the core at each --positions (gauge blocks; "set X mm, press Enter"), about a second averaged at
each (mean and std reported), a line fitted (meters_per_count, offset_m with their std) and checked on the
--check positions. pressure: the tank vented (atmospheric = the barometer's value) and each --references
point of a reference gauge (pa_per_count, zero_pa). The result (date, points, fit, residuals, uncertainty,
the board's IDN and port) replaces that node's section of --file (the others are kept); the nodes load it as
a params file. A point off the line (a mistyped gauge value) is one line and nothing is written. The boards
are talked to directly: the graph must not run. With --sim the sim's fixtures hold the cores and apply the
reference pressures (docs/commissioning.md).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from airdamper_rig.cli.rig_access import AccessError, add_sim_arguments

DEFAULT_FILE = Path("calibration.yaml")
LVDT_NODES = ("lvdt_base", "lvdt_sprung")


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"comma-separated numbers expected, got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=("lvdt", "pressure"), help="which calibration")
    parser.add_argument("node", nargs="?", help=f"lvdt: the LVDT node ({' or '.join(LVDT_NODES)})")
    add_sim_arguments(parser)
    parser.add_argument(
        "--file",
        type=Path,
        default=DEFAULT_FILE,
        help=f"the calibration file to update (default {DEFAULT_FILE})",
    )
    parser.add_argument(
        "--positions", type=_floats, default=[-5.0, 0.0, 5.0], metavar="MM,MM,...",
        help="lvdt: gauge positions of the fit [mm] (default -5,0,5: around where the rig moves, so the line "
        "is the LVDT's slope there and not a secant over its nonlinearity; at least two)",
    )  # fmt: skip
    parser.add_argument(
        "--check", type=_floats, default=[2.5], metavar="MM,...",
        help="lvdt: further positions that check the line [mm] (default 2.5; '' for none)",
    )  # fmt: skip
    parser.add_argument(
        "--tolerance-mm",
        type=float,
        default=0.05,
        help="lvdt: largest distance of a point from the line [mm]",
    )
    parser.add_argument(
        "--barometer-kpa", type=float, default=101.325, help="pressure: the barometer's reading [kPa abs]"
    )
    parser.add_argument(
        "--references", type=_floats, default=[300.0, 500.0], metavar="KPA,...",
        help="pressure: reference-gauge points [kPa abs] (default 300,500)",
    )  # fmt: skip
    parser.add_argument(
        "--tolerance-kpa", type=float, default=1.5, help="pressure: largest distance of a point from the line"
    )
    parser.add_argument(
        "--run-dir",
        type=Path,
        default=None,
        help="--sim: folder for sim_plant's logs (default runs/calibrate-*)",
    )


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.commissioning.calibration import CalibrationError
    from airdamper_rig.commissioning.session import SessionError

    if args.what == "lvdt" and args.node not in LVDT_NODES:
        print(f"airdamper calibrate: lvdt needs the node: {' or '.join(LVDT_NODES)}", file=sys.stderr)
        return 2
    try:
        result = calibrate(args)
    except (AccessError, CalibrationError, SessionError, OSError) as exc:
        print(f"airdamper calibrate: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nairdamper calibrate: interrupted; the valve is closed, nothing written", file=sys.stderr)
        return 130
    print(result.summary())
    print(f"calibration file: {args.file} ({result.node} updated)")
    return 0


def calibrate(args: argparse.Namespace, sim: Any = None, operator: Any = None) -> Any:
    """Run one calibration (``sim``/``operator`` given by `airdamper commission`) and write the file."""
    from airdamper_rig.cli.rig_access import Operator, SimOperator, SimRig

    owns_sim = sim is None and args.sim
    if owns_sim:
        run_dir = args.run_dir or Path("runs") / time.strftime("calibrate-%Y%m%d-%H%M%S")
        sim = SimRig(run_dir.resolve(), args.params, args.real_time_factor).start()
    elif sim is None and args.yes:
        raise AccessError("--yes needs --sim: on the real rig a person sets the gauge blocks")
    try:
        if operator is None:
            operator = SimOperator(sim, args.yes) if sim is not None else Operator()
        document = _existing(args.file)  # a damaged file stops here, before anything is measured
        result = _measure(args, sim, operator)
        _write(args.file, document, result)
        return result
    finally:
        if owns_sim:
            sim.close()


def _measure(args: argparse.Namespace, sim: Any, operator: Any) -> Any:
    from airdamper_rig.cli.rig_access import params_in_effect, refuse_running_nodes
    from airdamper_rig.commissioning.calibration import calibrate_lvdt, calibrate_pressure
    from airdamper_rig.commissioning.session import BoardSession
    from airdamper_rig.runfolder import utc_now

    if sim is not None:
        refuse_running_nodes(sim.client)
    else:
        from airdamper_rig.rosclient import RosClient

        with RosClient("airdamper_calibrate") as client:
            refuse_running_nodes(client)
    node = args.node if args.what == "lvdt" else "pressure_controller"
    port = params_in_effect(args.params, sim)[node].get("port")
    if not port:
        raise AccessError(
            f"no port for {node}: give the ports file (--params, from `airdamper boards --write`)"
        )
    rate = {"lvdt_base": 250.0, "lvdt_sprung": 250.0, "pressure_controller": 100.0}[node]
    with BoardSession({node: str(port)}, {node: rate}) as session:
        if session.wait_identity(node, 10.0) is None:
            raise AccessError(f"{node}: the board on {port} does not answer")
        if args.what == "lvdt":
            operator.say(f"calibrating {node} on {port}: the core at {len(args.positions)} positions")
            return calibrate_lvdt(
                session, node, operator, [1e-3 * v for v in args.positions], [1e-3 * v for v in args.check],
                date=utc_now(), tolerance_m=1e-3 * args.tolerance_mm,
            )  # fmt: skip
        operator.say(
            f"calibrating the transducer on {port}: vented, then {len(args.references)} reference(s)"
        )
        return calibrate_pressure(
            session, operator, 1e3 * args.barometer_kpa, [1e3 * v for v in args.references],
            date=utc_now(), tolerance_pa=1e3 * args.tolerance_kpa,
        )  # fmt: skip


def _existing(path: Path) -> dict[str, Any]:
    import yaml

    from airdamper_rig.commissioning.calibration import CalibrationError, load_document

    if not path.is_file():
        return {}
    try:
        return load_document(path.read_text(), str(path), yaml.safe_load)
    except yaml.YAMLError as exc:
        raise CalibrationError(
            f"{path} is not valid YAML ({str(exc).splitlines()[0]}): not touched"
        ) from None


def _write(path: Path, document: dict[str, Any], result: Any) -> None:
    import yaml

    from airdamper_rig.commissioning.calibration import merge_calibration
    from airdamper_rig.runfolder import write_text_atomically

    header = (
        "# airdamper calibrate: the calibration in effect, one section per node (docs/commissioning.md)\n"
    )
    text = yaml.safe_dump(merge_calibration(document, result), sort_keys=False)
    write_text_atomically(path, header + text)
