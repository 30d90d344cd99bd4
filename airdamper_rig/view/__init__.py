"""Live view of the rig without ROS in the loop: ros2msg schemas for the Foxglove bridge, the Foxglove layout,
the state and server behind `airdamper view`'s local page, and a headless-Chromium driver for its tests.

No module here imports rclpy: the foxglove_bridge node and `airdamper view` wire ROS to them.
"""

import socket


def free_local_port() -> int:
    """A TCP port that is free on 127.0.0.1 now (for servers started right after)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port
