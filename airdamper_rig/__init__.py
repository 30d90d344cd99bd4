"""airdamper_rig: ROS 2 node graph and physics for the air-damped SDOF quarter-car rig."""

__version__ = "0.1.0"
