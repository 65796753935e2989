"""Playback timing core: bag (log) time -> wall time with rate, start offset, pause/resume, loop. Pure.

A message recorded at log time ``t`` is due when the playback clock's bag time reaches ``t``.
The clock advances ``rate`` bag-seconds per wall-second while running and stands still while
paused. Scheduling is against absolute targets, so lateness never accumulates over a bag.
With a start offset, messages before it are skipped, except that the last one of every latched
(transient-local) topic is published at once, so late joiners still get the map
(rosbag2 issues #1482, #2333).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass

from dsip_ros.bag.reader import BagMessage

_NS = 1_000_000_000


@dataclass(frozen=True)
class PlaybackConfig:
    rate: float = 1.0
    start_offset_s: float = 0.0
    loop: bool = False
    start_paused: bool = False
    topics: tuple[str, ...] = ()      # empty: every topic
    exclude: tuple[str, ...] = ()
    clock_hz: float = 0.0             # > 0: publish /clock from bag time at this wall rate
    delay_s: float = 0.0              # wait before playing (each loop), for discovery
    wait_for_subscribers_s: float = 0.0   # > 0: wait up to this long for >= 1 subscriber per topic

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"rate must be a finite number > 0, got {self.rate}")
        if not (math.isfinite(self.start_offset_s) and self.start_offset_s >= 0):
            raise ValueError(f"start offset must be >= 0 s, got {self.start_offset_s}")
        if not (math.isfinite(self.clock_hz) and self.clock_hz >= 0):
            raise ValueError(f"clock rate must be >= 0 Hz, got {self.clock_hz}")
        if self.delay_s < 0 or self.wait_for_subscribers_s < 0:
            raise ValueError("delay and wait-for-subscribers must be >= 0 s")
        overlap = set(self.topics) & set(self.exclude)
        if overlap:
            raise ValueError(f"topics both selected and excluded: {sorted(overlap)}")


def select_topics(available: Iterable[str], include: Sequence[str], exclude: Sequence[str]) -> list[str]:
    """Topics to play: ``include`` (all if empty) minus ``exclude``; unknown includes -> ValueError."""
    available = list(available)
    missing = [t for t in include if t not in available]
    if missing:
        raise ValueError(f"topics not in the bag: {missing} (it has {sorted(available)})")
    chosen = list(include) if include else available
    return [t for t in chosen if t not in set(exclude)]


class PlaybackClock:
    """Bag time as a function of wall time (``now``: a monotonic clock in seconds)."""

    def __init__(self, rate: float, *, now: Callable[[], float] = time.monotonic) -> None:
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be > 0, got {rate}")
        self.rate = rate
        self._now = now
        self._anchor_wall = now()
        self._anchor_bag_ns = 0
        self._paused = False

    def start(self, bag_time_ns: int, paused: bool = False) -> None:
        """(Re)start at ``bag_time_ns`` now (also used for each loop)."""
        self._anchor_wall = self._now()
        self._anchor_bag_ns = int(bag_time_ns)
        self._paused = paused

    @property
    def paused(self) -> bool:
        return self._paused

    def bag_now_ns(self) -> int:
        if self._paused:
            return self._anchor_bag_ns
        return self._anchor_bag_ns + round((self._now() - self._anchor_wall) * self.rate * _NS)

    def pause(self) -> None:
        if not self._paused:
            self._anchor_bag_ns = self.bag_now_ns()
            self._paused = True

    def resume(self) -> None:
        if self._paused:
            self._anchor_wall = self._now()
            self._paused = False

    def toggle(self) -> bool:
        """Pause if running, resume if paused; returns the new paused state."""
        if self._paused:
            self.resume()
        else:
            self.pause()
        return self._paused

    def seconds_until(self, log_time_ns: int) -> float:
        """Wall seconds until ``log_time_ns`` is due (<= 0: due now; inf while paused)."""
        if self._paused:
            return math.inf
        return (log_time_ns - self.bag_now_ns()) / self.rate / _NS


def with_start_offset(
    messages: Iterable[BagMessage], start_ns: int, latched_topics: Iterable[str],
) -> Iterator[tuple[BagMessage, bool]]:
    """Messages from ``start_ns`` on as (message, False); before them, the last message of each
    latched topic recorded before ``start_ns`` as (message, True) (to be published at once)."""
    latched = set(latched_topics)
    held: dict[str, BagMessage] = {}
    released = False
    for message in messages:
        if message.log_time_ns < start_ns:
            if message.topic in latched:
                held[message.topic] = message
            continue
        if not released:
            released = True
            for m in sorted(held.values(), key=lambda m: m.log_time_ns):
                yield m, True
        yield message, False
    if not released:
        for m in sorted(held.values(), key=lambda m: m.log_time_ns):
            yield m, True
