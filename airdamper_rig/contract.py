"""The graph's contract as plain data, importable without ROS: topic names, message types, QoS, column
lists, diagnostic levels and stamp conversions.

Nodes, the CLI, bring-up, bag replay, the foreign client and the tests take every name from here; the nodes
turn a :class:`Qos` into an rclpy profile (``nodes.qos.qos_profile``). README "Topics" documents it.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace
from typing import Protocol

# ---- node names of the graph (`airdamper up --sim`, in start order) ---------------------------------------
SIM_NODE_NAME = "sim_plant"
RIG_NODE_NAMES = (
    "cam_motor",
    "lvdt_base",
    "lvdt_sprung",
    "pressure_controller",
    "transmissibility_estimator",
)
GRAPH_NODE_NAMES = (SIM_NODE_NAME, *RIG_NODE_NAMES)

# ---- message types (ROS 2 ``pkg/msg/Name``) ----------------------------------------------------------------
JOINT_STATE = "sensor_msgs/msg/JointState"
FLUID_PRESSURE = "sensor_msgs/msg/FluidPressure"
FLOAT64 = "std_msgs/msg/Float64"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
STRING = "std_msgs/msg/String"
TIME_REFERENCE = "sensor_msgs/msg/TimeReference"
CLOCK_MSG = "rosgraph_msgs/msg/Clock"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"


@dataclass(frozen=True)
class Qos:
    """A QoS profile as plain data (history is always KEEP_LAST)."""

    depth: int
    reliable: bool = True
    transient_local: bool = False

    def with_depth(self, depth: int) -> Qos:
        return replace(self, depth=depth)


@dataclass(frozen=True)
class Topic:
    """One topic: name, message type and the QoS its publisher offers (subscribers may pick their depth)."""

    name: str
    type: str
    qos: Qos


MAX_LVDT_RATE_HZ = 2000.0  # the highest sample_rate_hz an LVDT board may be set to
# LVDT streams: reliable, at least one second of samples at any rate the boards may be set to
LVDT_QOS = Qos(depth=int(2 * MAX_LVDT_RATE_HZ))
LATCHED_QOS = Qos(depth=1, transient_local=True)

LVDT_BASE = Topic("/lvdt/base", JOINT_STATE, LVDT_QOS)
LVDT_SPRUNG = Topic("/lvdt/sprung", JOINT_STATE, LVDT_QOS)
CAM_JOINT_STATE = Topic("/cam/joint_state", JOINT_STATE, Qos(50))
CAM_COMMANDED_HZ = Topic("/cam/commanded_hz", FLOAT64, Qos(10))
DAMPER_PRESSURE = Topic("/damper/pressure", FLUID_PRESSURE, Qos(10))
DAMPER_PRESSURE_FILTERED = Topic("/damper/pressure_filtered", FLUID_PRESSURE, Qos(10))
DAMPER_PRESSURE_SETPOINT = Topic("/damper/pressure_setpoint", FLUID_PRESSURE, Qos(10))
DAMPER_VALVE_COMMAND = Topic("/damper/valve_command", FLOAT64, Qos(10))
DAMPER_ZETA_A = Topic("/damper/zeta_a", FLOAT64, Qos(10))
DAMPER_K = Topic("/damper/k", FLOAT64, Qos(10))
DAMPER_GAS_TEMPERATURE = Topic("/damper/gas_temperature", FLOAT64, Qos(10))  # tank gas [K], observed
TRANSMISSIBILITY_POINT = Topic("/transmissibility/point", FLOAT64_MULTI_ARRAY, Qos(50))
TRANSMISSIBILITY_CURVE = Topic("/transmissibility/curve", FLOAT64_MULTI_ARRAY, LATCHED_QOS)
TRANSMISSIBILITY_DWELL = Topic("/transmissibility/dwell", STRING, Qos(50))  # one JSON DwellRecord per dwell
SIM_GROUND_TRUTH = Topic("/sim/ground_truth", JOINT_STATE, Qos(100))
# sim only: each emulated board's exact counter at a plant instant (source = the board's port)
SIM_BOARD_CLOCK = Topic("/sim/board_clock", TIME_REFERENCE, Qos(50))
CLOCK = Topic("/clock", CLOCK_MSG, Qos(10))
DIAGNOSTICS = Topic("/diagnostics", DIAGNOSTIC_ARRAY, Qos(10))

TOPICS: tuple[Topic, ...] = (
    LVDT_BASE,
    LVDT_SPRUNG,
    CAM_JOINT_STATE,
    CAM_COMMANDED_HZ,
    DAMPER_PRESSURE,
    DAMPER_PRESSURE_FILTERED,
    DAMPER_PRESSURE_SETPOINT,
    DAMPER_VALVE_COMMAND,
    DAMPER_ZETA_A,
    DAMPER_K,
    DAMPER_GAS_TEMPERATURE,
    TRANSMISSIBILITY_POINT,
    TRANSMISSIBILITY_CURVE,
    TRANSMISSIBILITY_DWELL,
    SIM_GROUND_TRUTH,
    SIM_BOARD_CLOCK,
    CLOCK,
    DIAGNOSTICS,
)
"""Every topic of the graph (what ``airdamper sweep`` records)."""

# JointState names of the two rig LVDTs, by node name; any other LVDT node uses its name's suffix
LVDT_JOINT_NAMES = {"lvdt_base": "base", "lvdt_sprung": "sprung_mass"}
CAM_JOINT_NAME = "cam"


def lvdt_topic_name(node_name: str) -> str:
    """lvdt_base -> /lvdt/base, lvdt_sprung -> /lvdt/sprung, anything else -> /lvdt/<name>."""
    return "/lvdt/" + node_name.removeprefix("lvdt_")


def lvdt_joint_name(node_name: str) -> str:
    """lvdt_base -> base, lvdt_sprung -> sprung_mass, anything else -> the name without ``lvdt_``."""
    return LVDT_JOINT_NAMES.get(node_name, node_name.removeprefix("lvdt_"))


# ---- message layouts --------------------------------------------------------------------------------------
CURVE_COLUMNS: tuple[str, ...] = (
    "frequency_hz",
    "lambda",
    "mt1",
    "phase_deg",
    "mt1_std",
    "phase_std_deg",
    "mt1_ci95_low",
    "mt1_ci95_high",
    "thd_base",
    "thd_sprung",
    "snr_base_db",
    "snr_sprung_db",
    "n_base",
    "n_sprung",
    "t_start_s",
    "t_end_s",
    "k",
    "zeta_a",
    "pressure_pa",
    "frequency_std_hz",
    "steady",
    "converged",
)
"""Columns of /transmissibility/point and /transmissibility/curve (labels) and of curve.csv, in order."""

GROUND_TRUTH_NAMES: tuple[str, ...] = (
    "base",
    "sprung_mass",
    "cam",
    "chamber_1_pressure",
    "chamber_2_pressure",
    "tank_1_pressure",
    "tank_2_pressure",
    "operating_pressure",
    "tank_1_temperature",
    "tank_2_temperature",
    "valve_opening",
    "maxwell_node",
    "natural_frequency",
    "system_damping_ratio",
    "k",
    "zeta_a",
)
"""JointState names of /sim/ground_truth, in order (positions in SI; velocities of the first three). The last
four are the true rig's (sim_plant's plant.*) f1 [Hz], zeta1, k and zeta_a at the operating pressure."""


# ---- diagnostics ------------------------------------------------------------------------------------------
class Level(enum.StrEnum):
    """A /diagnostics level; ``code`` is diagnostic_msgs/DiagnosticStatus's byte value."""

    OK = "OK"
    WARN = "WARN"
    ERROR = "ERROR"
    STALE = "STALE"

    @property
    def code(self) -> int:
        return _LEVEL_CODES[self]


_LEVEL_CODES = {Level.OK: 0, Level.WARN: 1, Level.ERROR: 2, Level.STALE: 3}
DiagnosticValue = bool | int | float | str
"""A /diagnostics key/value's value (published as text)."""
DIAGNOSTICS_PERIOD_S = 1.0


# ---- stamps -----------------------------------------------------------------------------------------------
NS_PER_S = 1_000_000_000


class Stamp(Protocol):
    """Anything shaped like builtin_interfaces/Time (or rosgraph's clock field)."""

    sec: int
    nanosec: int


def stamp_parts(t_s: float) -> tuple[int, int]:
    """(sec, nanosec) of a time in seconds, rounded to the nanosecond."""
    sec, nanosec = divmod(round(t_s * NS_PER_S), NS_PER_S)
    return int(sec), int(nanosec)


def stamp_s(stamp: Stamp) -> float:
    """Seconds of a builtin_interfaces/Time (e.g. ``msg.header.stamp``)."""
    return stamp.sec + 1e-9 * stamp.nanosec
