"""Message definitions, type hashes and QoS records for bag metadata (rosbag2 formats, via rosbags)."""

from __future__ import annotations

import functools
import importlib
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from airdamper_rig.contract import NS_PER_S

# rmw's "infinite" duration as rosbag2 writes it into offered_qos_profiles
INFINITE_NS = 2**63 - 1


@functools.cache
def typestore() -> Typestore:
    """The ROS 2 Jazzy type store, extended on demand with .msg files found in the installed share dirs."""
    return get_typestore(Stores.ROS2_JAZZY)


def _msg_file(msgtype: str) -> Path | None:
    package, _, name = msgtype.split("/")
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory(package)) / "msg" / f"{name}.msg"
    except (ImportError, LookupError, ValueError):
        return None
    return path if path.is_file() else None


def message_definition(msgtype: str) -> tuple[str, str]:
    """(ros2msg definition text, RIHS01 type hash) of ``pkg/msg/Name``; ('', '') when it is unknown."""
    store = typestore()
    if msgtype not in store.fielddefs:
        path = _msg_file(msgtype) if msgtype.count("/") == 2 else None
        if path is None:
            return "", ""
        try:
            store.register(get_types_from_msg(path.read_text(), msgtype))
        except Exception:  # an unparsable or incomplete definition: record the bag without it
            return "", ""
    try:
        msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
        return msgdef, store.hash_rihs01(msgtype)
    except Exception:  # a nested type the store does not know
        return "", ""


def _time(ns: int) -> QosTime:
    ns = min(max(int(ns), 0), INFINITE_NS)
    return QosTime(sec=ns // NS_PER_S, nsec=ns % NS_PER_S)


def qos_record(
    *,
    history: int,
    depth: int,
    reliability: int,
    durability: int,
    deadline_ns: int,
    lifespan_ns: int,
    liveliness: int,
    liveliness_lease_ns: int,
    avoid_ros_namespace_conventions: bool = False,
) -> Qos:
    """A rosbags QoS record from rmw's integer policy values (rclpy's enum ``.value``) and durations in ns."""
    return Qos(
        history=QosHistory(history),
        depth=int(depth),
        reliability=QosReliability(reliability),
        durability=QosDurability(durability),
        deadline=_time(deadline_ns),
        lifespan=_time(lifespan_ns),
        liveliness=QosLiveliness(liveliness),
        liveliness_lease_duration=_time(liveliness_lease_ns),
        avoid_ros_namespace_conventions=bool(avoid_ros_namespace_conventions),
    )


def message_class(msgtype: str) -> Any:
    """The generated Python class of ``pkg/msg/Name``; ValueError naming the type when it is not installed."""
    package, _, name = msgtype.rpartition("/")
    try:
        return getattr(importlib.import_module(package.replace("/", ".")), name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ValueError(f"message type {msgtype} is not installed here ({exc})") from None
