"""``ros2 bag info``-style text for a bag. Pure."""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from pathlib import Path

from dsip_ros.bag.metadata import BagMetadata

_NS = 1_000_000_000


def human_size(n_bytes: int) -> str:
    size = float(n_bytes)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.1f} {unit}" if unit != "B" else f"{int(size)} B"
        size /= 1024
    return f"{size:.1f} GiB"


def _stamp(ns: int) -> str:
    when = dt.datetime.fromtimestamp(ns / _NS, tz=dt.UTC)
    return f"{when:%b %d %Y %H:%M:%S}.{ns % _NS:09d} UTC ({ns // _NS}.{ns % _NS:09d})"


def format_info(meta: BagMetadata, files: Sequence[Path]) -> str:
    size = sum(p.stat().st_size for p in files if p.exists())
    label = 19
    lines = [
        f"{'Files:':<{label}}{files[0].name if files else ''}",
        *(f"{'':<{label}}{p.name}" for p in files[1:]),
        f"{'Bag size:':<{label}}{human_size(size)}",
        f"{'Storage id:':<{label}}{meta.storage_identifier}",
        f"{'ROS Distro:':<{label}}{meta.ros_distro or 'unknown'}",
        f"{'Duration:':<{label}}{meta.duration_ns / _NS:.9f}s",
        f"{'Start:':<{label}}{_stamp(meta.starting_time_ns)}",
        f"{'End:':<{label}}{_stamp(meta.end_time_ns)}",
        f"{'Messages:':<{label}}{meta.message_count}",
    ]
    width = max((len(s.topic.name) for s in meta.topics), default=0)
    type_width = max((len(s.topic.type) for s in meta.topics), default=0)
    for i, s in enumerate(meta.topics):
        head = "Topic information:" if i == 0 else ""
        lines.append(
            f"{head:<{label}}Topic: {s.topic.name:<{width}} | Type: {s.topic.type:<{type_width}} | "
            f"Count: {s.message_count} | Serialization Format: {s.topic.serialization_format}"
        )
    if not meta.topics:
        lines.append(f"{'Topic information:':<{label}}(none)")
    for i, (key, value) in enumerate(meta.custom_data):
        lines.append(f"{'Custom data:' if i == 0 else '':<{label}}{key}={value}")
    return "\n".join(lines)
