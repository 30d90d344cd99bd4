"""Commissioning a rig (no ROS): find the boards, calibrate, check, keep the record (docs/commissioning.md).

``boards`` finds and identifies the serial boards and maps the nodes onto them, ``session`` streams several
boards at once, ``calibration`` fits the LVDT and transducer calibrations, ``preflight`` is the pre-flight
check, ``pipeline`` the resumable commissioning run. The CLI verbs (cli/boards.py, calibrate.py, check.py,
commission.py) wire them to the terminal and, with --sim, to the simulated rig.
"""
