"""Fill any ROS message with distinct non-default values, for round-trip tests."""

from __future__ import annotations

import importlib
import itertools
from typing import Any

_counter = itertools.count(1)

_INT_RANGES = {
    "octet": (0, 255), "uint8": (0, 255), "char": (0, 255), "int8": (-128, 127),
    "uint16": (0, 65535), "int16": (-32768, 32767), "uint32": (0, 2**32 - 1),
    "int32": (-(2**31), 2**31 - 1), "uint64": (0, 2**64 - 1), "int64": (-(2**63), 2**63 - 1),
}


def message_class(type_name: str) -> type:
    """'pkg/Type' or 'pkg/msg/Type' -> generated class."""
    parts = type_name.split("/")
    pkg, name = parts[0], parts[-1]
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _value(type_str: str, field: str) -> Any:
    n = next(_counter)
    if type_str.startswith("sequence<"):
        inner = type_str[len("sequence<"):-1].split(",")[0]
        return [_value(inner, field) for _ in range(2)]
    if type_str.startswith("string") or type_str.startswith("wstring"):
        return f"{field}_{n}"
    if type_str in ("double", "float"):
        return n + 0.25  # exactly representable in float32 too
    if type_str == "boolean":
        return True
    if type_str in _INT_RANGES:
        lo, hi = _INT_RANGES[type_str]
        if field in ("nanosec",):
            return n * 1000
        return min(hi, max(lo, n if lo >= 0 else -n))
    if "/" in type_str:
        return filled(message_class(type_str))
    raise TypeError(f"don't know how to fill {type_str!r} ({field})")


def filled(cls: type) -> Any:
    msg = cls()
    for name, type_str in msg.get_fields_and_field_types().items():
        if "[" in type_str:  # fixed-size arrays: keep the default size
            continue
        setattr(msg, name, _value(type_str, name))
    return msg
