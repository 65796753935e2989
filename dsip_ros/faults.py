"""Fault injection: the ``--fault SPEC`` grammar and a seeded model of a faulty link (pure core).

A link fault sits at the DDS boundary of one node, around its subscription callback: every message
that arrives is offered to a :class:`FaultLink`, which drops it, holds it for a delay, delivers it
twice or lets the next message overtake it, and hands on what is due. Times are the node's
simulation time (the deployment's clock, ``use_sim_time``), so a delay means the same in lockstep
and in realtime. Every decision about one message is drawn from an RNG seeded with the fault's
seed and the message's key (the plan's step), so every executor host makes the same decision about
the same plan, and a run is reproducible.

A kill fault names a node process and a simulation time: the launcher kills that process
(SIGKILL) when the bridge reports that time, and starts it again at once.

Grammar (``GRAMMAR`` is what a refused SPEC is answered with)::

    SPEC    := LINK | KILL
    LINK    := TOPIC '@' NODE ':' EFFECT (',' EFFECT)*
    TOPIC   := 'plan'                          (the only boundary with faults so far)
    NODE    := 'executor'                      (every executor host's plan subscription)
    EFFECT  := 'drop=' SHARE                   lose that share of the messages (0..1)
             | 'delay=' MS ['~' JITTER_MS]     hold each message MS ms (+- a uniform JITTER_MS)
             | 'duplicate=' SHARE              deliver that share twice
             | 'reorder=' SHARE                hold that share back until the next message is delivered
             | 'seed=' INT                     the RNG seed (default: from the run's seed)
    KILL    := 'kill-planner@' SECONDS         SIGKILL the planner at that simulation time, restart it
             | 'kill-executor@' SECONDS ['#' HOST_INDEX]   the same for an executor host (default 0)
"""

from __future__ import annotations

import math
import random
import re
from dataclasses import dataclass, replace

GRAMMAR = """\
--fault SPEC, repeatable. SPEC is one of:
  plan@executor:EFFECT[,EFFECT...]   faults on every executor host's plan subscription, EFFECT:
      drop=SHARE            lose that share of the plans (0..1), e.g. drop=0.3
      delay=MS[~JITTER_MS]  hold each plan MS ms of simulation time, +- a uniform jitter, e.g. delay=100~50
      duplicate=SHARE       deliver that share of the plans twice
      reorder=SHARE         hold that share back until the next plan has been delivered
      seed=INT              the RNG seed (default: derived from --seed)
  kill-planner@SECONDS      SIGKILL the planner at that simulation time; the launcher restarts it
  kill-executor@SECONDS[#I] SIGKILL executor host I (default 0) at that time; restarted likewise"""

LINK_TOPICS = ("plan",)
LINK_NODES = ("executor",)
KILL_TARGETS = ("planner", "executor")
MAX_DELAY_MS = 5000.0
_TIME_EPS_S = 1e-9


class FaultSpecError(ValueError):
    """A ``--fault`` SPEC that does not follow the grammar or whose values are out of range."""

    def __init__(self, spec: str, why: str) -> None:
        super().__init__(f"bad --fault {spec!r}: {why}\n{GRAMMAR}")
        self.spec = spec
        self.why = why


def _share(name: str, value: float) -> None:
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"{name} must be a share between 0 and 1, got {value}")


@dataclass(frozen=True)
class LinkFault:
    """Faults on one boundary: ``topic`` as received by ``node``."""

    topic: str = "plan"
    node: str = "executor"
    drop: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    seed: int | None = None

    def __post_init__(self) -> None:
        if self.topic not in LINK_TOPICS:
            raise ValueError(f"topic must be one of {', '.join(LINK_TOPICS)}, got {self.topic!r}")
        if self.node not in LINK_NODES:
            raise ValueError(f"node must be one of {', '.join(LINK_NODES)}, got {self.node!r}")
        for name in ("drop", "duplicate", "reorder"):
            _share(name, getattr(self, name))
        for name in ("delay_ms", "jitter_ms"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= MAX_DELAY_MS):
                raise ValueError(f"{name} must be between 0 and {MAX_DELAY_MS:.0f} ms, got {value}")
        if self.jitter_ms > self.delay_ms:
            raise ValueError(f"the jitter ({self.jitter_ms} ms) cannot exceed the delay "
                             f"({self.delay_ms} ms): a message cannot arrive before it was sent")
        if not (self.drop or self.delay_ms or self.duplicate or self.reorder):
            raise ValueError("the fault has no effect (give drop, delay, duplicate or reorder)")

    @property
    def boundary(self) -> str:
        return f"{self.topic}@{self.node}"

    def spec(self) -> str:
        """The canonical SPEC text (parses back to this fault)."""
        parts = []
        if self.drop:
            parts.append(f"drop={self.drop:g}")
        if self.delay_ms:
            parts.append(f"delay={self.delay_ms:g}" + (f"~{self.jitter_ms:g}" if self.jitter_ms else ""))
        if self.duplicate:
            parts.append(f"duplicate={self.duplicate:g}")
        if self.reorder:
            parts.append(f"reorder={self.reorder:g}")
        if self.seed is not None:
            parts.append(f"seed={self.seed}")
        return f"{self.boundary}:{','.join(parts)}"


@dataclass(frozen=True)
class KillFault:
    """SIGKILL a node process at simulation time ``at_s`` and restart it."""

    target: str
    at_s: float
    host_index: int = 0

    def __post_init__(self) -> None:
        if self.target not in KILL_TARGETS:
            raise ValueError(f"target must be one of {', '.join(KILL_TARGETS)}, got {self.target!r}")
        if not (math.isfinite(self.at_s) and self.at_s > 0):
            raise ValueError(f"the kill time must be a positive number of seconds, got {self.at_s}")
        if self.host_index < 0 or (self.target == "planner" and self.host_index != 0):
            raise ValueError(f"host index {self.host_index} is not valid for kill-{self.target}")

    @property
    def child_name(self) -> str:
        return "planner" if self.target == "planner" else f"executor_host_{self.host_index}"

    def spec(self) -> str:
        tail = f"#{self.host_index}" if self.target == "executor" and self.host_index else ""
        return f"kill-{self.target}@{self.at_s:g}{tail}"


Fault = LinkFault | KillFault

_KILL = re.compile(r"^kill-([a-z]+)@([^#]+)(?:#(\d+))?$")
_LINK = re.compile(r"^([a-z_]+)@([a-z_]+):(.+)$")
_NUMBER = r"[0-9]+(?:\.[0-9]*)?"
_DELAY = re.compile(rf"^({_NUMBER})(?:~({_NUMBER}))?$")


def _number(spec: str, name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise FaultSpecError(spec, f"{name} needs a number, got {text!r}") from exc
    if not math.isfinite(value):
        raise FaultSpecError(spec, f"{name} needs a finite number, got {text!r}")
    return value


def parse_fault(spec: str) -> Fault:
    """One SPEC -> a LinkFault or KillFault; FaultSpecError (with the grammar) otherwise."""
    text = spec.strip()
    m = _KILL.match(text)
    if m:
        target, at, host = m.groups()
        try:
            return KillFault(target=target, at_s=_number(spec, "the kill time", at),
                             host_index=int(host) if host is not None else 0)
        except ValueError as exc:
            if isinstance(exc, FaultSpecError):
                raise
            raise FaultSpecError(spec, str(exc)) from exc
    m = _LINK.match(text)
    if not m:
        raise FaultSpecError(spec, "expected TOPIC@NODE:EFFECT[,EFFECT...] or kill-TARGET@SECONDS")
    topic, node, effects = m.groups()
    values: dict[str, object] = {}
    for effect in effects.split(","):
        name, sep, value = effect.partition("=")
        if not sep or not value:
            raise FaultSpecError(spec, f"effect {effect!r} is not NAME=VALUE")
        if name in values or (name == "delay" and "delay_ms" in values):
            raise FaultSpecError(spec, f"{name} is given twice")
        if name in ("drop", "duplicate", "reorder"):
            values[name] = _number(spec, name, value)
        elif name == "delay":
            d = _DELAY.match(value)
            if not d:
                raise FaultSpecError(spec, f"delay needs MS or MS~JITTER_MS in milliseconds, got {value!r}")
            values["delay_ms"] = float(d.group(1))
            values["jitter_ms"] = float(d.group(2) or 0.0)
        elif name == "seed":
            if not re.fullmatch(r"[0-9]+", value):
                raise FaultSpecError(spec, f"seed needs a non-negative integer, got {value!r}")
            values["seed"] = int(value)
        else:
            raise FaultSpecError(spec, f"unknown effect {name!r}")
    try:
        return LinkFault(topic=topic, node=node, **values)
    except ValueError as exc:
        raise FaultSpecError(spec, str(exc)) from exc


def parse_faults(specs: list[str] | tuple[str, ...], run_seed: int) -> tuple[Fault, ...]:
    """Every SPEC of a run, link faults given a seed from ``run_seed`` when they have none; a
    boundary or a process named twice is refused (their effects would compose unclearly)."""
    faults: list[Fault] = []
    seen: set[str] = set()
    for i, spec in enumerate(specs):
        fault = parse_fault(spec)
        if isinstance(fault, LinkFault):
            key = fault.boundary
            if fault.seed is None:
                fault = replace(fault, seed=run_seed * 1000 + i)
        else:
            key = fault.child_name
        if key in seen:
            raise FaultSpecError(spec, f"{key} already has a fault: give every effect in one SPEC")
        seen.add(key)
        faults.append(fault)
    return tuple(faults)


class FaultLink:
    """A faulty link for one boundary: ``offer`` what arrives, take ``due`` what it delivers.

    Mutable (its queue and counters); the decisions about a message depend only on the fault, its
    seed and the message's key."""

    def __init__(self, fault: LinkFault) -> None:
        self.fault = fault
        self._seed = fault.seed if fault.seed is not None else 0
        self._queue: list[tuple[float, int, object]] = []    # (deliver at s, order, message)
        self._held: list[tuple[float, object]] = []          # waiting for the next message to pass
        self._order = 0
        self.offered = 0
        self.dropped = 0
        self.delayed = 0
        self.duplicated = 0
        self.reordered = 0
        self.delivered = 0

    def _push(self, at_s: float, message: object) -> None:
        self._queue.append((at_s, self._order, message))
        self._order += 1

    def offer(self, message: object, now_s: float, key: object) -> None:
        """``message`` (with key ``key``, e.g. its step) reaches the link at time ``now_s``."""
        f = self.fault
        rng = random.Random(f"{self._seed}/{key}")
        u_drop, u_dup, u_reorder, u_jitter = rng.random(), rng.random(), rng.random(), rng.random()
        self.offered += 1
        if u_drop < f.drop:
            self.dropped += 1
            return
        delay_ms = f.delay_ms + (2.0 * u_jitter - 1.0) * f.jitter_ms
        at_s = now_s + max(delay_ms, 0.0) / 1000.0
        if delay_ms > 0:
            self.delayed += 1
        if u_reorder < f.reorder:
            self.reordered += 1
            self._held.append((at_s, message))
            if u_dup < f.duplicate:
                self.duplicated += 1
                self._held.append((at_s, message))
            return
        self._push(at_s, message)
        if u_dup < f.duplicate:
            self.duplicated += 1
            self._push(at_s, message)
        # held messages go right after the first message that passes them
        for held_at_s, held in self._held:
            self._push(max(held_at_s, at_s), held)
        self._held.clear()

    def due(self, now_s: float) -> list:
        """The messages delivered by ``now_s``, in delivery order."""
        ready = sorted(q for q in self._queue if q[0] <= now_s + _TIME_EPS_S)
        if ready:
            self._queue = [q for q in self._queue if q[0] > now_s + _TIME_EPS_S]
            self.delivered += len(ready)
        return [message for _, _, message in ready]

    @property
    def in_flight(self) -> int:
        return len(self._queue) + len(self._held)

    def counts(self) -> dict[str, int | str]:
        return {"spec": self.fault.spec(), "offered": self.offered, "dropped": self.dropped,
                "delayed": self.delayed, "duplicated": self.duplicated, "reordered": self.reordered,
                "delivered": self.delivered, "in_flight": self.in_flight}
