"""The ``foxglove_bridge`` node's settings (its parameters): the server, what it offers, its periods."""

from __future__ import annotations

from dataclasses import dataclass

from airdamper_rig.parameters import ParameterSpec, ParameterTable


@dataclass(frozen=True)
class BridgeConfig:
    """The WebSocket server and the forwarding (periods are wall-clock [s])."""

    address: str = "127.0.0.1"
    port: int = 8765  # 0 = any free port
    # a string, not a string array: a typed but empty string array would be uninitialized, and break
    # get_parameters
    topics: str = ""
    discovery_period_s: float = 1.0
    time_period_s: float = 0.1
    batch_period_s: float = 0.05
    call_timeout_s: float = 5.0
    queue_depth: int = 100
    client_backlog_messages: int = 1024

    def offered_topics(self) -> list[str]:
        """The ``topics`` list, unresolved (empty = every topic)."""
        return [t.strip() for t in self.topics.split(",") if t.strip()]


BRIDGE_PARAMETERS = ParameterTable(
    [
        ParameterSpec("address", "address the WebSocket server binds", read_only=True),
        ParameterSpec("port", "WebSocket port (0 = any free port)", 0, 65535, read_only=True),
        ParameterSpec("topics", "comma-separated topics to offer (empty = every topic)", read_only=True),
        ParameterSpec(
            "discovery_period_s",
            "wall-clock period of looking for new topics and services [s]",
            0.1,
            60.0,
            read_only=True,
        ),
        ParameterSpec(
            "time_period_s",
            "wall-clock period of broadcasting the node clock [s]",
            0.01,
            10.0,
            read_only=True,
        ),
        ParameterSpec(
            "batch_period_s",
            "forward in batches, one per period [s] (0 = each message at once)",
            0.0,
            1.0,
            read_only=True,
        ),
        ParameterSpec(
            "call_timeout_s",
            "timeout of one parameter or service call into the graph [s]",
            0.1,
            120.0,
            read_only=True,
        ),
        ParameterSpec(
            "queue_depth", "depth of each forwarding subscription [messages]", 1, 100_000, read_only=True
        ),
        ParameterSpec(
            "client_backlog_messages",
            "messages queued per client before the oldest is dropped",
            16,
            1_000_000,
            read_only=True,
        ),
    ]
)
