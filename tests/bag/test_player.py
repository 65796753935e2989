"""Playback timing: rate, pause/resume, start offset with latched topics, topic selection."""

from __future__ import annotations

import math

import pytest

from dsip_ros.bag.player import PlaybackClock, PlaybackConfig, select_topics, with_start_offset
from dsip_ros.bag.reader import BagMessage


class FakeTime:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_clock_runs_at_rate_and_stands_still_when_paused() -> None:
    now = FakeTime()
    clock = PlaybackClock(10.0, now=now)
    clock.start(5_000_000_000)
    now.t += 0.1
    assert clock.bag_now_ns() == 6_000_000_000
    assert clock.seconds_until(7_000_000_000) == pytest.approx(0.1)
    clock.pause()
    now.t += 50
    assert clock.bag_now_ns() == 6_000_000_000 and math.isinf(clock.seconds_until(7_000_000_000))
    assert clock.toggle() is False
    now.t += 0.05
    assert clock.bag_now_ns() == 6_500_000_000


def test_clock_start_paused_and_restart() -> None:
    now = FakeTime()
    clock = PlaybackClock(1.0, now=now)
    clock.start(0, paused=True)
    now.t += 3
    assert clock.bag_now_ns() == 0 and clock.paused
    clock.resume()
    now.t += 2
    assert clock.bag_now_ns() == 2_000_000_000
    clock.start(0)
    assert clock.bag_now_ns() == 0


def _m(topic: str, t: int) -> BagMessage:
    return BagMessage(topic, b"", t, t)


def test_start_offset_keeps_the_last_latched_message() -> None:
    msgs = [_m("/map", 0), _m("/s", 1), _m("/map", 2), _m("/s", 3), _m("/s", 5), _m("/map", 6)]
    out = list(with_start_offset(msgs, 4, ["/map"]))
    assert out == [(_m("/map", 2), True), (_m("/s", 5), False), (_m("/map", 6), False)]
    assert list(with_start_offset(msgs, 100, ["/map"])) == [(_m("/map", 6), True)]
    assert [m for m, _ in with_start_offset(msgs, 0, [])] == msgs


def test_select_topics() -> None:
    assert select_topics(["/a", "/b", "/c"], [], ["/b"]) == ["/a", "/c"]
    assert select_topics(["/a", "/b"], ["/b"], []) == ["/b"]
    with pytest.raises(ValueError, match="not in the bag"):
        select_topics(["/a"], ["/x"], [])


@pytest.mark.parametrize("kwargs", [{"rate": 0}, {"rate": math.inf}, {"start_offset_s": -1},
                                    {"clock_hz": -1}, {"topics": ("/a",), "exclude": ("/a",)}])
def test_bad_playback_config(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        PlaybackConfig(**kwargs)
