"""rosbag2's ``offered_qos_profiles``: QoS of a topic's publishers as YAML (metadata version 9).

Pure: profiles are the frozen ``QosData`` below, with policy names as strings (``keep_last``,
``reliable``, ``transient_local``, ``automatic``) and durations as ``{sec, nsec}``, the form
rosbag2 Jazzy writes into metadata.yaml (a list) and into MCAP channel metadata (a YAML string).
``to_rclpy`` / ``from_rclpy`` convert to rclpy's ``QoSProfile`` (rclpy imported lazily).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import yaml

INFINITE_NS = 2**63 - 1   # RMW_DURATION_INFINITE, written as sec 9223372036, nsec 854775807
_NS = 1_000_000_000

HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
LIVELINESS = ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
              "best_available")


@dataclass(frozen=True)
class QosData:
    """One offered QoS profile, as rosbag2 stores it."""

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = "automatic"
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, allowed in (("history", HISTORY), ("reliability", RELIABILITY),
                              ("durability", DURABILITY), ("liveliness", LIVELINESS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"QoS {name} {getattr(self, name)!r} is not one of {allowed}")
        if self.depth < 0:
            raise ValueError(f"QoS depth must be >= 0, got {self.depth}")
        for name in ("deadline_ns", "lifespan_ns", "liveliness_lease_duration_ns"):
            if not 0 <= getattr(self, name) <= INFINITE_NS:
                raise ValueError(f"QoS {name} must be in [0, 2**63-1], got {getattr(self, name)}")


def _duration_dict(ns: int) -> dict[str, int]:
    return {"sec": ns // _NS, "nsec": ns % _NS}


def _duration_ns(value: Any, name: str) -> int:
    if not isinstance(value, dict) or "sec" not in value or "nsec" not in value:
        raise ValueError(f"QoS {name} must be a mapping with sec and nsec, got {value!r}")
    ns = int(value["sec"]) * _NS + int(value["nsec"])
    return min(ns, INFINITE_NS)


def _policy(value: Any, allowed: tuple[str, ...], name: str) -> str:
    if isinstance(value, int) and not isinstance(value, bool):  # metadata version <= 8 used enums
        return allowed[value] if 0 <= value < len(allowed) else "unknown"
    text = str(value).lower()
    if text not in allowed:
        raise ValueError(f"QoS {name} {value!r} is not one of {allowed}")
    return text


def to_dicts(profiles: Iterable[QosData]) -> list[dict[str, Any]]:
    return [
        {
            "history": p.history, "depth": p.depth, "reliability": p.reliability,
            "durability": p.durability, "deadline": _duration_dict(p.deadline_ns),
            "lifespan": _duration_dict(p.lifespan_ns), "liveliness": p.liveliness,
            "liveliness_lease_duration": _duration_dict(p.liveliness_lease_duration_ns),
            "avoid_ros_namespace_conventions": p.avoid_ros_namespace_conventions,
        }
        for p in profiles
    ]


def from_dicts(items: Sequence[Any] | None) -> list[QosData]:
    if items is None:
        return []
    if not isinstance(items, list):
        raise ValueError(f"offered_qos_profiles must be a list, got {type(items).__name__}")
    profiles = []
    for item in items:
        if not isinstance(item, dict):
            raise ValueError(f"an offered QoS profile must be a mapping, got {item!r}")
        profiles.append(QosData(
            history=_policy(item.get("history", "keep_last"), HISTORY, "history"),
            depth=int(item.get("depth", 0)),
            reliability=_policy(item.get("reliability", "reliable"), RELIABILITY, "reliability"),
            durability=_policy(item.get("durability", "volatile"), DURABILITY, "durability"),
            deadline_ns=_duration_ns(item.get("deadline", _duration_dict(INFINITE_NS)), "deadline"),
            lifespan_ns=_duration_ns(item.get("lifespan", _duration_dict(INFINITE_NS)), "lifespan"),
            liveliness=_policy(item.get("liveliness", "automatic"), LIVELINESS, "liveliness"),
            liveliness_lease_duration_ns=_duration_ns(
                item.get("liveliness_lease_duration", _duration_dict(INFINITE_NS)),
                "liveliness_lease_duration"),
            avoid_ros_namespace_conventions=bool(item.get("avoid_ros_namespace_conventions", False)),
        ))
    return profiles


def dump(profiles: Iterable[QosData]) -> str:
    """YAML string (MCAP channel metadata ``offered_qos_profiles``)."""
    items = to_dicts(profiles)
    return yaml.safe_dump(items, sort_keys=False) if items else ""


def load(text: str) -> list[QosData]:
    """Parse an ``offered_qos_profiles`` YAML string ('' -> no profiles)."""
    if not text.strip():
        return []
    try:
        return from_dicts(yaml.safe_load(text))
    except yaml.YAMLError as exc:
        raise ValueError(f"offered_qos_profiles is not valid YAML: {exc}") from exc


# --- choosing a QoS from the offers (as rosbag2's recorder and player do) ---------------------

def adapted(offers: Sequence[QosData], depth: int) -> QosData:
    """One QoS compatible with every offer: reliable only if all offer reliable, transient-local
    only if all offer transient-local; keep_last with ``depth``; no deadline or lifespan."""
    if depth < 1:
        raise ValueError(f"depth must be >= 1, got {depth}")
    reliable = bool(offers) and all(o.reliability == "reliable" for o in offers)
    latched = bool(offers) and all(o.durability == "transient_local" for o in offers)
    return QosData(
        history="keep_last", depth=depth,
        reliability="reliable" if reliable else "best_effort",
        durability="transient_local" if latched else "volatile",
    )


# --- rclpy conversions (lazy import) ----------------------------------------------------------

def from_rclpy(profile: Any) -> QosData:
    """rclpy QoSProfile (e.g. from get_publishers_info_by_topic) -> QosData."""
    def name(enum_value: Any, allowed: tuple[str, ...]) -> str:
        text = getattr(enum_value, "name", str(enum_value)).lower()
        return text if text in allowed else "unknown"

    return QosData(
        history=name(profile.history, HISTORY), depth=int(profile.depth),
        reliability=name(profile.reliability, RELIABILITY),
        durability=name(profile.durability, DURABILITY),
        deadline_ns=min(int(profile.deadline.nanoseconds), INFINITE_NS),
        lifespan_ns=min(int(profile.lifespan.nanoseconds), INFINITE_NS),
        liveliness=name(profile.liveliness, LIVELINESS),
        liveliness_lease_duration_ns=min(int(profile.liveliness_lease_duration.nanoseconds), INFINITE_NS),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def to_rclpy(qos: QosData) -> Any:
    """QosData -> rclpy QoSProfile ('unknown'/'system_default' policies become the defaults)."""
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

    def policy(enum: Any, value: str, default: Any) -> Any:
        return default if value in ("unknown", "best_available") else enum[value.upper()]

    def duration(ns: int) -> Any:
        return Duration(nanoseconds=0) if ns >= INFINITE_NS else Duration(nanoseconds=ns)

    history = policy(HistoryPolicy, qos.history, HistoryPolicy.KEEP_LAST)
    return QoSProfile(
        history=history, depth=max(qos.depth, 1),
        reliability=policy(ReliabilityPolicy, qos.reliability, ReliabilityPolicy.RELIABLE),
        durability=policy(DurabilityPolicy, qos.durability, DurabilityPolicy.VOLATILE),
        deadline=duration(qos.deadline_ns), lifespan=duration(qos.lifespan_ns),
        liveliness=policy(LivelinessPolicy, qos.liveliness, LivelinessPolicy.AUTOMATIC),
        liveliness_lease_duration=duration(qos.liveliness_lease_duration_ns),
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions,
    )
