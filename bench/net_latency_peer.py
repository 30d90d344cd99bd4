"""One side of bench/bench_net.py: ``pub SECONDS RATE_HZ`` or ``sub SECONDS`` (prints JSON latencies).

The publisher sends sensor_msgs/JointState on /bench/lvdt (reliable, depth 1000, like /lvdt/*) stamped
with the wall clock; the subscriber records receive time minus stamp. Both run on one machine (namespaces
share the clock), so the difference is the one-way latency of the DDS path under test.
"""

from __future__ import annotations

import json
import sys
import time


def main() -> int:
    role, seconds = sys.argv[1], float(sys.argv[2])
    from sensor_msgs.msg import JointState

    from airdamper_rig.contract import stamp_parts, stamp_s
    from airdamper_rig.rosclient import RosClient

    with RosClient(f"bench_net_{role}") as client:
        if role == "pub":
            period_s = 1.0 / float(sys.argv[3])
            publisher = client.node.create_publisher(JointState, "/bench/lvdt", 1000)
            deadline = time.monotonic() + seconds
            next_s = time.monotonic()
            while time.monotonic() < deadline:
                msg = JointState(name=["base"], position=[0.001])
                msg.header.stamp.sec, msg.header.stamp.nanosec = stamp_parts(time.time())
                publisher.publish(msg)
                next_s += period_s
                time.sleep(max(0.0, next_s - time.monotonic()))
            return 0
        latencies_ms: list[float] = []
        client.subscribe(
            "/bench/lvdt",
            JointState,
            lambda m: latencies_ms.append(1e3 * (time.time() - stamp_s(m.header.stamp))),
            1000,
        )
        time.sleep(seconds)
        print(json.dumps({"latencies_ms": latencies_ms}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
