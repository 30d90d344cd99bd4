"""The contract's plain-data QoS as rclpy profiles; a subscription QoS that matches what is offered."""

from __future__ import annotations

from collections.abc import Iterable

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from airdamper_rig.contract import (
    Qos,
)


def qos_profile(qos: Qos) -> QoSProfile:
    """The rclpy profile of a contract QoS (KEEP_LAST)."""
    return QoSProfile(
        depth=qos.depth,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE if qos.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if qos.transient_local else DurabilityPolicy.VOLATILE,
    )


def matching_qos(offered: Iterable[QoSProfile], depth: int) -> QoSProfile:
    """A subscription QoS that matches every offered publisher QoS: reliable / transient_local only when
    every publisher offers it (a stricter request would not match)."""
    offered = list(offered)
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )
