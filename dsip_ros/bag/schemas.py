"""ros2msg schema text and RIHS01 type hashes of installed message types.

The complete definition is built as rosbag2's local message definition source does: the root
``.msg`` text verbatim, then for every dependency not yet seen (depth first, the dependencies of
one file in sorted order) a newline, a line of 80 ``=``, ``MSG: <type as referenced>`` and that
type's text. Definitions are read from ``share/<pkg>/msg/<Type>.msg`` through ament_index; the
type hash from ``share/<pkg>/msg/<Type>.json`` (written by rosidl).
"""

from __future__ import annotations

import functools
import json
import re
from pathlib import Path

from dsip_ros.bag.errors import SchemaNotFoundError

DELIMITER = "=" * 80
PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
})
# the first word of a line followed by an optional array suffix and whitespace: a field type
_FIELD_TYPE = re.compile(r"^\s*([A-Za-z0-9_/]+)(?:\[[^\]]*\])?\s+", re.MULTILINE)
_TYPE_NAME = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(?:([A-Za-z][A-Za-z0-9_]*)/)?([A-Za-z][A-Za-z0-9_]*)$")


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> (pkg, 'msg', 'Type'); ValueError otherwise."""
    match = _TYPE_NAME.match(type_name)
    if not match:
        raise ValueError(f"message type {type_name!r} is not of the form pkg/msg/Type or pkg/Type")
    pkg, namespace, name = match.groups()
    return pkg, namespace or "msg", name


def canonical_type_name(type_name: str) -> str:
    """'pkg/Type' -> 'pkg/msg/Type' (the form ROS 2 graph APIs and rosbag2 use)."""
    pkg, namespace, name = split_type_name(type_name)
    return f"{pkg}/{namespace}/{name}"


def _share_dir(package: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        return Path(get_package_share_directory(package))
    except (PackageNotFoundError, ValueError, LookupError) as exc:
        raise SchemaNotFoundError(
            f"package {package!r} is not installed (not on AMENT_PREFIX_PATH); install it or run `make msgs`"
        ) from exc


def _interface_file(type_name: str, suffix: str) -> Path:
    pkg, namespace, name = split_type_name(type_name)
    path = _share_dir(pkg) / namespace / f"{name}{suffix}"
    if not path.is_file():
        raise SchemaNotFoundError(f"no {path.name} for {type_name} in {path.parent}")
    return path


@functools.cache
def msg_text(type_name: str) -> str:
    """The verbatim .msg text of one type."""
    return _interface_file(type_name, ".msg").read_text(encoding="utf-8")


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types referenced by a .msg text, sorted, as written (pkg/Type)."""
    deps: set[str] = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in PRIMITIVE_TYPES:
            continue
        deps.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(deps)


@functools.cache
def message_definition(type_name: str) -> str:
    """The complete ros2msg definition of ``type_name`` (root first, dependencies concatenated)."""
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth > 50:
            raise SchemaNotFoundError(f"definition of {type_name} nests deeper than 50 levels")
        text = msg_text(name)
        parts = [text]
        for dep in msg_dependencies(text, split_type_name(name)[0]):
            if dep in seen:
                continue
            seen.add(dep)
            parts.append(f"\n{DELIMITER}\nMSG: {dep}\n")
            parts.append(expand(dep, depth + 1))
        return "".join(parts)

    return expand(type_name, 0)


@functools.cache
def type_hash(type_name: str) -> str:
    """RIHS01 hash of ``type_name`` from its rosidl ``.json`` ('' if the file has none)."""
    canonical = canonical_type_name(type_name)
    try:
        data = json.loads(_interface_file(type_name, ".json").read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise SchemaNotFoundError(f"type description of {type_name} is not valid JSON: {exc}") from exc
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == canonical:
            return str(entry.get("hash_string", ""))
    return ""
