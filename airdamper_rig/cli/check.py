"""`airdamper check [--sim] [--params FILE] [--json]`: the pre-flight check of the rig's boards.

Every board answers with the kind its node expects, streams at the commanded rate on a clock within spec;
each LVDT is quiet at rest and away from its ends; the vented transducer reads the barometer; a short fill
pulse raises the pressure as the valve model predicts and a vent brings it back, every reading explained by
the safety observer; the cam turns at a low speed as the encoder says, and stops (commissioning/preflight.py).
One line per check: PASS/WARN/FAIL, its part (board, lvdt, valve, cam, pressure) and why. Exit 0 only when
nothing FAILs. Ctrl-C (or SIGTERM) at any point: STOP to every board, cam stopped, valve closed.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from airdamper_rig.cli.rig_access import AccessError, add_sim_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_sim_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")
    parser.add_argument(
        "--barometer-kpa",
        type=float,
        default=101.325,
        help="the barometer's reading [kPa abs] (default 101.325)",
    )
    parser.add_argument(
        "--run-dir", type=Path, default=None, help="--sim: folder for sim_plant's logs (default runs/check-*)"
    )


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.cli.rig_access import SimRig
    from airdamper_rig.cli.sigterm import stop_on_sigterm
    from airdamper_rig.commissioning.session import SessionError

    stop_on_sigterm()
    sim = None
    try:
        if args.sim:
            run_dir = args.run_dir or Path("runs") / time.strftime("check-%Y%m%d-%H%M%S")
            sim = SimRig(run_dir.resolve(), args.params, args.real_time_factor).start()
        results = check(args.params, sim, 1e3 * args.barometer_kpa, echo=not args.json)
    except (AccessError, SessionError, ValueError) as exc:
        print(f"airdamper check: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(
            "\nairdamper check: interrupted; every board sent STOP (cam stopped, valve closed)",
            file=sys.stderr,
        )
        return 130
    finally:
        if sim is not None:
            sim.close()
    return report(results, args.json)


def report(results: list[Any], as_json: bool) -> int:
    from airdamper_rig.commissioning.preflight import summary_line

    failed = any(r.level == "FAIL" for r in results)
    if as_json:
        print(json.dumps({"passed": not failed, "results": [r.as_dict() for r in results]}, indent=2))
    else:
        print(summary_line(results))
    return 1 if failed else 0


def check(
    params_files: list[Path], sim: Any, barometer_pa: float, *, echo: bool = True, spec: Any = None
) -> list[Any]:
    """Run the pre-flight check on the rig the params describe (with ``sim``: the simulated one)."""
    from airdamper_rig.cli.rig_access import params_in_effect, refuse_running_nodes
    from airdamper_rig.commissioning.preflight import CheckSpec, Preflight
    from airdamper_rig.commissioning.session import BoardSession

    params = params_in_effect(params_files, sim)
    rig = rig_under_test(params, barometer_pa)
    pairs = BoardClockPairs(sim.client) if sim is not None else None
    if sim is not None:
        refuse_running_nodes(sim.client)
    else:
        from airdamper_rig.rosclient import RosClient

        with RosClient("airdamper_check") as client:
            refuse_running_nodes(client)

    def echo_line(result: Any) -> None:
        if echo:
            print(result.line(), flush=True)

    with BoardSession(rig.ports, rig.rates_hz) as session:
        preflight = Preflight(
            session, rig, spec or CheckSpec(), clock_pairs=pairs.of if pairs else None, report=echo_line
        )
        return preflight.run()


def rig_under_test(params: dict[str, dict[str, Any]], barometer_pa: float) -> Any:
    """The RigUnderTest of the parameters in effect (ports, calibrations, rates, valve model, limits)."""
    from airdamper_rig.commissioning.preflight import RigUnderTest
    from airdamper_rig.control.pressure_loop import PRESSURE_CONTROLLER_PARAMETERS, PressureControllerConfig
    from airdamper_rig.devices.calibration import (
        LVDT_CHANNEL_PARAMETERS,
        PRESSURE_CALIBRATION_PARAMETERS,
        LvdtChannelConfig,
        PressureCalibration,
    )
    from airdamper_rig.model.geometry import GEOMETRY_PARAMETERS, RigGeometry

    controller = params["pressure_controller"]
    geometry = GEOMETRY_PARAMETERS.build(RigGeometry(), controller)
    config = PRESSURE_CONTROLLER_PARAMETERS.build(PressureControllerConfig.for_rig(geometry), controller)
    lvdt = {
        node: LVDT_CHANNEL_PARAMETERS.build(LvdtChannelConfig(), params[node])
        for node in ("lvdt_base", "lvdt_sprung")
    }
    ports = {node: str(values["port"]) for node, values in params.items() if values.get("port")}
    missing = sorted(set(params) - set(ports))
    if missing:
        raise AccessError(f"no port for {', '.join(missing)}: give the ports file (--params)")
    rates = {
        "cam_motor": float(params["cam_motor"].get("sample_rate_hz", 100.0)),
        "lvdt_base": lvdt["lvdt_base"].sample_rate_hz,
        "lvdt_sprung": lvdt["lvdt_sprung"].sample_rate_hz,
        "pressure_controller": config.sample_rate_hz,
    }
    return RigUnderTest(
        ports=ports,
        lvdt={node: channel.calibration for node, channel in lvdt.items()},
        transducer=PRESSURE_CALIBRATION_PARAMETERS.build(PressureCalibration(), controller),
        valve=config.valve,
        limits=config.limits,
        rates_hz=rates,
        barometer_pa=barometer_pa,
    )


class BoardClockPairs:
    """The sim's exact (device counter, plant time) pairs of each board (/sim/board_clock), by port."""

    def __init__(self, client: Any) -> None:
        from sensor_msgs.msg import TimeReference

        from airdamper_rig.contract import SIM_BOARD_CLOCK, stamp_s

        self._lock = threading.Lock()
        self._pairs: dict[str, list[tuple[int, float]]] = defaultdict(list)

        def on_pair(msg: Any) -> None:
            counter_us = msg.time_ref.sec * 1_000_000 + msg.time_ref.nanosec // 1000
            with self._lock:
                self._pairs[msg.source].append((counter_us, stamp_s(msg.header.stamp)))

        client.subscribe(SIM_BOARD_CLOCK.name, TimeReference, on_pair, 200)

    def of(self, port: str) -> list[tuple[int, float]]:
        with self._lock:
            return list(self._pairs.get(port, []))
