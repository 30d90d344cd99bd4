"""The whole graph against the simulated plant, started for one experiment and waited on until it is up."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from airdamper_rig.bringup.graph import Graph


def start_sim_graph(
    out: Path,
    params_files: Sequence[Path],
    real_time_factor: float | None,
    up_timeout_s: float,
    damper_attached: bool = True,
    firmware: bool = False,
) -> Graph:
    """Bring up the whole graph against the simulated plant (logs in out/logs) and wait until it is up;
    ``damper_attached`` False unhooks the sim plant's damper and tells the pressure controller; with
    ``firmware`` every board runs its firmware image (config/sim_firmware.yaml). The caller stops it."""
    from airdamper_rig.bringup.graph import Graph

    overrides: dict[str, dict[str, object]] = {"sim_plant": {}}
    if real_time_factor is not None:
        overrides["sim_plant"]["real_time_factor"] = float(real_time_factor)
    if not damper_attached:
        overrides["sim_plant"]["plant.damper_attached"] = False
        overrides["pressure_controller"] = {"damper_attached": False}
    graph = Graph(out, sim=True, firmware=firmware, params_files=list(params_files), overrides=overrides)
    print(f"starting the simulated graph (logs in {out / 'logs'}) ...", file=sys.stderr)
    try:
        graph.start()
        graph.wait_until_up(timeout_s=up_timeout_s)
    except BaseException:
        graph.stop()
        raise
    return graph
