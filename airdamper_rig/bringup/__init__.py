"""Bring-up of the node graph without the ros2 CLI: executable resolution, process supervision, the graph."""
