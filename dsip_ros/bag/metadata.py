"""The bag's metadata (``metadata.yaml``, rosbag2 version 9): frozen values, YAML in and out. Pure."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import yaml

from dsip_ros.bag import qos_yaml
from dsip_ros.bag.errors import BagFormatError
from dsip_ros.bag.qos_yaml import QosData

VERSION = 9
STORAGE_ID = "mcap"
ROOT_KEY = "rosbag2_bagfile_information"


@dataclass(frozen=True)
class TopicInfo:
    """A recorded topic: name, type (pkg/msg/Type), offered QoS of its publishers, type hash."""

    name: str
    type: str
    offered_qos: tuple[QosData, ...] = ()
    type_hash: str = ""
    serialization_format: str = "cdr"

    def __post_init__(self) -> None:
        if not self.name.startswith("/"):
            raise ValueError(f"topic name must be absolute (start with /), got {self.name!r}")
        if self.type.count("/") != 2:
            raise ValueError(f"topic type must be pkg/msg/Type, got {self.type!r} for {self.name}")


@dataclass(frozen=True)
class TopicStats:
    topic: TopicInfo
    message_count: int


@dataclass(frozen=True)
class FileInfo:
    path: str                 # relative to the bag directory
    starting_time_ns: int
    duration_ns: int
    message_count: int


@dataclass(frozen=True)
class BagMetadata:
    files: tuple[FileInfo, ...]
    topics: tuple[TopicStats, ...]
    starting_time_ns: int
    duration_ns: int
    message_count: int
    custom_data: tuple[tuple[str, str], ...] = ()
    ros_distro: str = "jazzy"
    storage_identifier: str = STORAGE_ID
    version: int = VERSION
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False)

    @property
    def custom(self) -> dict[str, str]:
        return dict(self.custom_data)

    @property
    def end_time_ns(self) -> int:
        return self.starting_time_ns + self.duration_ns

    def topic(self, name: str) -> TopicStats:
        for stats in self.topics:
            if stats.topic.name == name:
                return stats
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        info = {
            "version": self.version,
            "storage_identifier": self.storage_identifier,
            "duration": {"nanoseconds": self.duration_ns},
            "starting_time": {"nanoseconds_since_epoch": self.starting_time_ns},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": s.topic.name,
                        "type": s.topic.type,
                        "serialization_format": s.topic.serialization_format,
                        "offered_qos_profiles": qos_yaml.to_dicts(s.topic.offered_qos),
                        "type_description_hash": s.topic.type_hash,
                    },
                    "message_count": s.message_count,
                }
                for s in self.topics
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [f.path for f in self.files],
            "files": [
                {
                    "path": f.path,
                    "starting_time": {"nanoseconds_since_epoch": f.starting_time_ns},
                    "duration": {"nanoseconds": f.duration_ns},
                    "message_count": f.message_count,
                }
                for f in self.files
            ],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": self.ros_distro,
        }
        return {ROOT_KEY: info}

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=False)

    @classmethod
    def from_yaml(cls, text: str | bytes, source: str = "metadata.yaml") -> BagMetadata:
        """Parse metadata.yaml (text, or the file's bytes); anything malformed -> BagFormatError."""
        if isinstance(text, bytes):
            try:
                text = text.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise BagFormatError(f"{source} is not UTF-8 text ({exc})") from exc
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise BagFormatError(f"{source} is not valid YAML: {exc}") from exc
        if not isinstance(data, dict) or ROOT_KEY not in data:
            raise BagFormatError(f"{source} has no {ROOT_KEY!r} key: not a rosbag2 metadata file")
        info = data[ROOT_KEY]
        try:
            version = int(info["version"])
            topics = []
            for item in info.get("topics_with_message_count") or []:
                meta = item["topic_metadata"]
                offered = meta.get("offered_qos_profiles", [])
                profiles = (qos_yaml.load(offered) if isinstance(offered, str)
                            else qos_yaml.from_dicts(offered))
                topics.append(TopicStats(
                    topic=TopicInfo(
                        name=meta["name"], type=meta["type"],
                        offered_qos=tuple(profiles),
                        type_hash=str(meta.get("type_description_hash", "") or ""),
                        serialization_format=meta.get("serialization_format", "cdr"),
                    ),
                    message_count=int(item.get("message_count", 0)),
                ))
            files_raw = info.get("files") or [
                {"path": p, "starting_time": {"nanoseconds_since_epoch": 0}, "duration": {"nanoseconds": 0},
                 "message_count": 0}
                for p in info.get("relative_file_paths") or []
            ]
            files = tuple(
                FileInfo(
                    path=str(f["path"]),
                    starting_time_ns=int(f["starting_time"]["nanoseconds_since_epoch"]),
                    duration_ns=int(f["duration"]["nanoseconds"]),
                    message_count=int(f.get("message_count", 0)),
                )
                for f in files_raw
            )
            custom = info.get("custom_data") or {}
            if not isinstance(custom, dict):
                raise ValueError("custom_data must be a mapping")
            return cls(
                files=files, topics=tuple(topics),
                starting_time_ns=int(info["starting_time"]["nanoseconds_since_epoch"]),
                duration_ns=int(info["duration"]["nanoseconds"]),
                message_count=int(info["message_count"]),
                custom_data=tuple((str(k), str(v)) for k, v in custom.items()),
                ros_distro=str(info.get("ros_distro", "") or ""),
                storage_identifier=str(info.get("storage_identifier", "")),
                version=version,
            )
        # AttributeError: e.g. a list where a mapping belongs
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise BagFormatError(
                f"{source} is not valid rosbag2 metadata ({type(exc).__name__}: {exc})"
            ) from exc
