"""The parts of the ``foxglove_bridge`` node (nodes/foxglove_bridge.py), one concern each."""
