"""rosbag2 ``metadata.yaml`` (version 9, as rosbag2 Jazzy writes it): built from what is on disk, emitted
as block YAML without a YAML library (the recorder rewrites it twice a second), replaced atomically."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import dump_qos_v9

METADATA_VERSION = 9
ROS_DISTRO = "jazzy"


def _scalar(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    return json.dumps(str(value))  # a double-quoted YAML scalar


def yaml_text(value: Any, indent: int = 0) -> str:
    """Block-style YAML of dicts, lists and scalars (strings double-quoted), ending in a newline."""
    pad = " " * indent
    if isinstance(value, dict):
        if not value:
            return pad + "{}\n"
        out = []
        for key, item in value.items():
            if isinstance(item, dict | list) and item:
                out.append(f"{pad}{key}:\n{yaml_text(item, indent + 2)}")
            else:
                out.append(f"{pad}{key}: {_inline(item)}\n")
        return "".join(out)
    if isinstance(value, list):
        if not value:
            return pad + "[]\n"
        out = []
        for item in value:
            text = yaml_text(item, indent + 2) if isinstance(item, dict | list) and item else None
            out.append(f"{pad}- {text.lstrip()}" if text else f"{pad}- {_inline(item)}\n")
        return "".join(out)
    return pad + _scalar(value) + "\n"


def _inline(value: Any) -> str:
    if isinstance(value, dict):
        return "{}"
    if isinstance(value, list):
        return "[]"
    return _scalar(value)


@dataclass(frozen=True)
class TopicEntry:
    name: str
    msgtype: str
    serialization_format: str
    offered_qos_profiles: Sequence[Qos]
    type_description_hash: str
    message_count: int


@dataclass(frozen=True)
class FileEntry:
    path: str
    start_ns: int
    end_ns: int
    message_count: int


def bag_metadata(
    storage: str,
    topics: Sequence[TopicEntry],
    files: Sequence[FileEntry],
    *,
    compression_format: str = "",
    compression_mode: str = "",
    ros_distro: str = ROS_DISTRO,
    custom_data: dict[str, str] | None = None,
) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (bag start/duration from the files' messages)."""
    counted = [f for f in files if f.message_count]
    start = min((f.start_ns for f in counted), default=0)
    end = max((f.end_ns for f in counted), default=0)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": storage,
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.message_count for f in files),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msgtype,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": dump_qos_v9(list(t.offered_qos_profiles)),
                    "type_description_hash": t.type_description_hash,
                },
                "message_count": t.message_count,
            }
            for t in topics
        ],
        "compression_format": compression_format,
        "compression_mode": compression_mode,
        "relative_file_paths": [f.path for f in files],
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": f.start_ns if f.message_count else 0},
                "duration": {"nanoseconds": f.end_ns - f.start_ns if f.message_count else 0},
                "message_count": f.message_count,
            }
            for f in files
        ],
        "custom_data": custom_data,
        "ros_distro": ros_distro,
    }


def metadata_text(info: dict[str, Any]) -> str:
    """metadata.yaml's text for a ``rosbag2_bagfile_information`` mapping."""
    return yaml_text({"rosbag2_bagfile_information": info})


def write_metadata(bag_dir: Path, info: dict[str, Any]) -> None:
    """Replace ``bag_dir``/metadata.yaml atomically (temp file + rename)."""
    tmp = bag_dir / "metadata.yaml.tmp"
    try:
        tmp.write_text(metadata_text(info), "utf8")
        os.replace(tmp, bag_dir / "metadata.yaml")
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
