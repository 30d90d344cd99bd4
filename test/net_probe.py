"""What one participant on a host gets from the graph: ``python net_probe.py SECONDS ZETA_A`` prints JSON.

Run inside a namespace host by test/test_net_netns.py (and bench/bench_net.py) with the environment of the
participant under test: the lab's own profile (AIRDAMPER_NET), an intruder's XML profile, or plain DDS.
For SECONDS it collects the node names it sees and /lvdt/base samples, and tries once the parameter
services of pressure_controller are there to set target_zeta_a = ZETA_A (again after a set that got no answer
within 5 s). It prints what it has got so far
every 0.2 s (the last line is the result), so a probe that crashes still says what it received.
"""

from __future__ import annotations

import json
import sys
import time


def main() -> int:
    duration_s, zeta_a = float(sys.argv[1]), float(sys.argv[2])
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from airdamper_rig.rosclient import RosClient

    result: dict[str, object] = {"nodes": [], "samples": 0, "param": "unreachable"}
    with RosClient("net_probe") as client:
        samples: list[JointState] = []
        client.subscribe("/lvdt/base", JointState, samples.append, 1000)
        params = client.parameter_client("/pressure_controller")
        seen: set[str] = set()
        deadline = time.monotonic() + duration_s
        print(json.dumps(result), flush=True)  # so far: a probe that dies (Fast DDS aborts) leaves this
        while time.monotonic() < deadline:
            seen |= {name for name, _ in client.node.get_node_names_and_namespaces()} - {"net_probe"}
            # an unanswered set is tried again until the end (a loaded machine answers late, not never)
            if result["param"] in ("unreachable", "no answer") and params.services_are_ready():
                try:
                    answer = client.wait_for(
                        params.set_parameters([Parameter("target_zeta_a", value=zeta_a)]), 5
                    )
                    outcome = answer.results[0]
                    result["param"] = "set" if outcome.successful else f"refused: {outcome.reason}"
                except TimeoutError:
                    result["param"] = "no answer"
            time.sleep(0.2)
            result["nodes"], result["samples"] = sorted(seen), len(samples)
            print(json.dumps(result), flush=True)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
