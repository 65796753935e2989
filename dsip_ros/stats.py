"""Latency summaries shared by the bridge, the planner and the benchmarks (pure)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

LATENCY_KEYS = ("p50", "p95", "p99", "max")


def latency_percentiles(values_ms: Sequence[float], ndigits: int | None = None) -> dict[str, float]:
    """{p50, p95, p99, max} of ``values_ms`` (all 0.0 when empty), optionally rounded."""
    if len(values_ms) == 0:
        return dict.fromkeys(LATENCY_KEYS, 0.0)
    arr = np.asarray(values_ms, dtype=float)
    out = {
        "p50": float(np.percentile(arr, 50)), "p95": float(np.percentile(arr, 95)),
        "p99": float(np.percentile(arr, 99)), "max": float(arr.max()),
    }
    return out if ndigits is None else {k: round(v, ndigits) for k, v in out.items()}
