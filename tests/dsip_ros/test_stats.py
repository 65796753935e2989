from __future__ import annotations

import pytest

from dsip_ros.stats import latency_percentiles


def test_latency_percentiles() -> None:
    values = list(range(1, 101))
    out = latency_percentiles(values)
    assert out["p50"] == pytest.approx(50.5) and out["max"] == 100.0
    assert out["p95"] == pytest.approx(95.05) and out["p99"] == pytest.approx(99.01)
    assert latency_percentiles([]) == {"p50": 0.0, "p95": 0.0, "p99": 0.0, "max": 0.0}
    assert latency_percentiles([1.23456], ndigits=2)["p50"] == 1.23
