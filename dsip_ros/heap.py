"""The start-up heap kept out of Python's full garbage collections (no ROS).

A planner process holds a few hundred thousand objects once torch, numba, rclpy and the map are
loaded. CPython's generational collector scans all of them in every full (generation-2)
collection, which it starts on its own whenever enough objects have survived into the oldest
generation: on the 2-core dev box such a collection took about 270 ms with 274 000 objects, inside
a planning query whose period is 0.4 s (the spike of a `dsip bench planner --bag`
query at 8-lane MaxD, confirm 298 ms against 33). ``gc.freeze`` moves every object alive now into
a permanent generation that collections skip; objects made later are collected as before, so
garbage cycles of the queries are still freed. Call it once, after start-up and before the
first timed query.
"""

from __future__ import annotations

import gc


def freeze_startup_heap() -> int:
    """Collect what start-up left as garbage, then freeze the rest; returns how many objects are
    frozen (the collector stays enabled for objects made from now on)."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
