"""Where a process's DDS traffic may go: this host only by default, or the secured graph of ``net.env``.

Every process of the rig (nodes, ``airdamper`` commands, the foreign client) calls
:func:`ensure_dds_isolation` before it creates a ROS context.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path

DISCOVERY_PROFILE = Path(__file__).with_name("fastdds_discovery.xml")
"""Fast DDS's defaults but for a participant announcement every 0.5 s instead of 3 s (the file says why)."""


def ensure_dds_isolation(environ: MutableMapping[str, str] | None = None, node: str | None = None) -> None:
    """Default ROS_AUTOMATIC_DISCOVERY_RANGE to LOCALHOST (in ``environ``, else os.environ) unless set, and
    on Fast DDS the participant profile :data:`DISCOVERY_PROFILE` unless a profile file is set.

    With AIRDAMPER_NET set, the secured TLS profile of airdamper_rig.net instead (``node``: the graph node
    the environment is for); raises airdamper_rig.net.NetError when it cannot be set up.
    """
    env = os.environ if environ is None else environ
    if env.get("AIRDAMPER_NET") or env.get("AIRDAMPER_PEERS"):
        from airdamper_rig.net.env import apply_net_environment  # cryptography: import on use

        apply_net_environment(env, node)
        return
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") == "rmw_fastrtps_cpp":
        env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(DISCOVERY_PROFILE))
