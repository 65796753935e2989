"""Shared harness of the property-based boundary tests (``test_*_fuzz.py``) and of the soak.

A boundary is a hypothesis strategy of bad (and good) inputs plus a ``check(input)`` that feeds
one input to the code under test, asserts the contract (a typed error or a counted reason, never
anything else) and returns the outcome of every item it judged, as reason strings. The tests run
a boundary with a fixed, derandomized budget (``ci_settings``); ``tests.fuzz_soak`` runs it for
10,000 inputs and reports the reasons, the crashes and the slowest input.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import signal
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

# a single input taking longer than this is a hang (the slowest seen take milliseconds)
INPUT_TIME_LIMIT_S = 10.0

Check = Callable[[Any], Iterable[str]]


class InputTimeout(Exception):
    """One input ran past INPUT_TIME_LIMIT_S."""


@contextlib.contextmanager
def time_limit(seconds: float = INPUT_TIME_LIMIT_S) -> Iterator[None]:
    """Raise InputTimeout in the main thread once ``seconds`` have passed (a Python-level hang)."""
    def _expired(signum, frame):
        raise InputTimeout(f"one input took more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, _expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def ci_settings(max_examples: int) -> settings:
    """A fixed budget, the same inputs on every run (no example database, derandomized)."""
    return settings(max_examples=max_examples, derandomize=True, database=None, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
                    print_blob=True)


def timed_check(check: Check, value: Any) -> tuple[list[str], float]:
    """One input under the time limit: its outcomes and the seconds it took. The garbage collector
    is held off meanwhile: a full collection of the harness's own objects (hypothesis keeps every
    input it generated) can take seconds on a loaded machine, which is not the input's time; it
    runs right after, once the time is taken."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter()
        with time_limit():
            outcomes = list(check(value))
        return outcomes, time.perf_counter() - t0
    finally:
        if enabled:
            gc.enable()


def run_check(check: Check, value: Any) -> list[str]:
    """One input under the time limit (see timed_check); its outcomes."""
    return timed_check(check, value)[0]


@dataclasses.dataclass
class SoakResult:
    boundary: str
    inputs: int = 0
    outcomes: Counter = dataclasses.field(default_factory=Counter)
    crashes: list[str] = dataclasses.field(default_factory=list)
    max_input_s: float = 0.0
    wall_s: float = 0.0

    def lines(self) -> list[str]:
        out = [f"{self.boundary}: {self.inputs} inputs in {self.wall_s:.1f} s, "
               f"crashes {len(self.crashes)}, max time per input {self.max_input_s * 1e3:.1f} ms"]
        for reason, count in sorted(self.outcomes.items(), key=lambda kv: (-kv[1], kv[0])):
            out.append(f"    {count:8d}  {reason}")
        out.extend(f"    CRASH {c}" for c in self.crashes[:10])
        return out


def soak(boundary: str, strategy: st.SearchStrategy, check: Check, n: int, seed: int = 0) -> SoakResult:
    """Run ``check`` on ``n`` generated inputs without stopping at a failure: every exception
    that escapes (a contract assertion included) is counted as a crash, with the input."""
    result = SoakResult(boundary)

    @hypothesis_seed(seed)
    @settings(max_examples=n, database=None, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def body(value: Any) -> None:
        result.inputs += 1
        t0 = time.perf_counter()
        try:
            outcomes, seconds = timed_check(check, value)
        except Exception as exc:
            seconds = time.perf_counter() - t0
            result.crashes.append(f"{type(exc).__name__}: {exc} <- {value!r:.300}")
        else:
            result.outcomes.update(outcomes)
        result.max_input_s = max(result.max_input_s, seconds)

    t0 = time.perf_counter()
    body()
    result.wall_s = time.perf_counter() - t0
    return result
