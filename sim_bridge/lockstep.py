"""The lockstep protocol, pure: what one simulation step waits for, and the accounting of misses.

Step numbering follows SumoSession: the states of step k are the vehicles AFTER the k-th
``simulationStep`` (the first published states are step 1). A command is stamped with the step it is
FOR, i.e. the step during which it is executed (the message's "simulation step this command is
for"): commands answering the states of step k carry ``step == k + 1`` and are applied before
stepping to k + 1. After the bridge publishes the states of step k it waits (wall-clock timeout) for
- the Plan with ``plan.step == k`` (the states it was made from) when the controller is
  planner-driven and ``k % period == 0``;
- one VehicleCommandArray with ``step == k + 1`` from every executor host.
A host that misses the deadline is
counted and logged with the vehicles it owns; those vehicles (and any vehicle its host left out of
its array) fall back to SUMO for that step. Late, duplicate and foreign arrays are counted too.

In realtime mode the same accounting is used without waiting: whatever arrived for step k by the
next timer tick is applied, the rest is counted as missed.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from dsip_ros.types import VehicleCommand
from vehicle_agents.assignment import host_for_vehicle, host_id

PLANNING_PERIOD_STEPS = 4


def needs_plan(step: int, planner_driven: bool, period_steps: int = PLANNING_PERIOD_STEPS) -> bool:
    """Whether step ``step`` waits for a plan (the seed plans every 4 steps, Algorithm 1)."""
    if period_steps < 1:
        raise ValueError(f"planning period must be >= 1 step, got {period_steps}")
    return planner_driven and step % period_steps == 0


@dataclass(frozen=True)
class StepOutcome:
    """What a finished step wait produced."""

    step: int
    commands: tuple[VehicleCommand, ...]
    missing_hosts: tuple[str, ...]                 # hosts whose array did not arrive in time
    released_vehicles: tuple[str, ...]             # vehicles without a command (fall back to SUMO)
    plan_missing: bool
    timed_out: bool
    missing_by_host: tuple[tuple[str, tuple[str, ...]], ...] = ()   # (host, its vehicles) per miss

    @property
    def complete(self) -> bool:
        return not self.missing_hosts and not self.plan_missing


@dataclass
class LockstepStats:
    """Counters over a whole run (mutable accumulator; ``to_json_dict`` for metrics.json)."""

    steps: int = 0
    steps_timed_out: int = 0
    host_misses: Counter = field(default_factory=Counter)      # host id -> steps missed
    plan_misses: int = 0
    vehicles_released_missing_host: int = 0
    vehicles_missing_in_array: int = 0
    late_arrays: int = 0
    duplicate_arrays: int = 0
    unknown_host_arrays: int = 0
    late_plans: int = 0

    def to_json_dict(self) -> dict:
        return {
            "steps": self.steps,
            "steps_timed_out": self.steps_timed_out,
            "host_misses": dict(sorted(self.host_misses.items())),
            "host_misses_total": sum(self.host_misses.values()),
            "plan_misses": self.plan_misses,
            "vehicles_released_missing_host": self.vehicles_released_missing_host,
            "vehicles_missing_in_array": self.vehicles_missing_in_array,
            "late_arrays": self.late_arrays,
            "duplicate_arrays": self.duplicate_arrays,
            "unknown_host_arrays": self.unknown_host_arrays,
            "late_plans": self.late_plans,
        }


class StepTracker:
    """Collects the messages of the current step and decides when it is complete.

    Usage per step: ``begin(command_step, vehicle_ids, plan_step)`` (``plan_step`` None when the step
    needs no plan); feed ``on_commands`` / ``on_plan`` as
    messages arrive (any step; stale ones are counted and dropped); ``complete()`` tells whether to
    stop waiting; ``finish(timed_out)`` returns the :class:`StepOutcome` and updates the stats.
    """

    def __init__(self, num_hosts: int) -> None:
        if num_hosts < 0:
            raise ValueError(f"number of executor hosts must be >= 0, got {num_hosts}")
        self.num_hosts = num_hosts
        self._host_ids = {host_id(i): i for i in range(num_hosts)}
        self.stats = LockstepStats()
        self._step: int | None = None
        self._vehicles_by_host: dict[str, tuple[str, ...]] = {}
        self._arrays: dict[str, tuple[VehicleCommand, ...]] = {}
        self._plan_step: int | None = None
        self._plan_seen = False
        self._early_plans: set[int] = set()
        self._owner: dict[str, str] = {}     # vehicle id -> host id (cache of the hash)

    @property
    def step(self) -> int | None:
        return self._step

    def begin(self, step: int, vehicle_ids: Iterable[str], plan_step: int | None) -> None:
        by_host: dict[str, list[str]] = {h: [] for h in self._host_ids}
        if self.num_hosts:
            owner = self._owner
            for vid in vehicle_ids:
                h = owner.get(vid)
                if h is None:
                    if len(owner) > 100_000:
                        owner.clear()
                    h = owner[vid] = host_id(host_for_vehicle(vid, self.num_hosts))
                by_host[h].append(vid)
        self._step = step
        self._vehicles_by_host = {h: tuple(v) for h, v in by_host.items()}
        self._arrays = {}
        self._plan_step = plan_step
        self._plan_seen = plan_step is not None and plan_step in self._early_plans
        if plan_step is not None:
            self._early_plans = {s for s in self._early_plans if s > plan_step}

    def on_commands(self, step: int, sender: str, commands: Sequence[VehicleCommand]) -> bool:
        """Offer one host's array; True when it belongs to the current step and was kept."""
        if sender not in self._host_ids:
            self.stats.unknown_host_arrays += 1
            return False
        if self._step is None or step < self._step:
            self.stats.late_arrays += 1
            return False
        if step > self._step:
            # cannot happen in lockstep (hosts answer published states); count it as foreign
            self.stats.unknown_host_arrays += 1
            return False
        if sender in self._arrays:
            self.stats.duplicate_arrays += 1
            return False
        self._arrays[sender] = tuple(commands)
        return True

    def on_plan(self, step: int) -> None:
        """A plan made from the states of ``step`` arrived."""
        if self._plan_step is not None and step == self._plan_step:
            self._plan_seen = True
        elif self._step is None or step >= self._step:
            self._early_plans.add(step)
        else:
            self.stats.late_plans += 1

    def missing_hosts(self) -> tuple[str, ...]:
        return tuple(h for h in self._host_ids if h not in self._arrays)

    def complete(self) -> bool:
        return self._step is not None and not self.missing_hosts() and (
            self._plan_seen or self._plan_step is None
        )

    def finish(self, timed_out: bool) -> StepOutcome:
        if self._step is None:
            raise RuntimeError("finish() called before begin()")
        missing = self.missing_hosts()
        released: list[str] = []
        commands: list[VehicleCommand] = []
        by_host: list[tuple[str, tuple[str, ...]]] = []
        for h in self._host_ids:
            owned = self._vehicles_by_host.get(h, ())
            if h in missing:
                by_host.append((h, owned))
                released.extend(owned)
                self.stats.host_misses[h] += 1
                self.stats.vehicles_released_missing_host += len(owned)
                continue
            cmds = self._arrays[h]
            commands.extend(cmds)
            covered = {c.vehicle_id for c in cmds}
            absent = [v for v in owned if v not in covered]
            released.extend(absent)
            self.stats.vehicles_missing_in_array += len(absent)
        plan_missing = self._plan_step is not None and not self._plan_seen
        self.stats.steps += 1
        self.stats.plan_misses += int(plan_missing)
        self.stats.steps_timed_out += int(timed_out)
        outcome = StepOutcome(
            step=self._step, commands=tuple(commands), missing_hosts=missing,
            released_vehicles=tuple(released), plan_missing=plan_missing, timed_out=timed_out,
            missing_by_host=tuple(by_host),
        )
        self._step = None
        self._plan_step = None
        return outcome

    def vehicles_of(self, sender: str) -> tuple[str, ...]:
        return self._vehicles_by_host.get(sender, ())


def wait_budget_s(timeout_s: float) -> float:
    """Validated lockstep timeout (wall-clock seconds)."""
    if not (math.isfinite(timeout_s) and timeout_s > 0):
        raise ValueError(f"lockstep timeout must be a positive number of seconds, got {timeout_s}")
    return timeout_s


def plan_header_from_cdr(data: bytes) -> tuple[int, int]:
    """(plan_id, step) of a serialized dsip_msgs/Plan, read without deserializing the trajectories.

    The bridge only needs to know THAT the plan of a step arrived; deserializing hundreds of
    trajectories per plan in the process that owns the simulation would cost it wall time. Layout
    (XCDR1): 4-byte encapsulation, header.stamp (int32 sec, uint32 nanosec), header.frame_id
    (uint32 length incl. NUL + bytes), then uint64 plan_id and uint64 step aligned to 8 from the
    end of the encapsulation. Raises ValueError on data too short or with an unknown encapsulation.
    """
    if len(data) < 16 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError("not a CDR-encapsulated message")
    endian = "<" if data[1] == 1 else ">"
    (str_len,) = struct.unpack_from(endian + "I", data, 12)
    rel = 12 + 4 + str_len - 4
    rel = (rel + 7) & ~7
    off = rel + 4
    if off + 16 > len(data):
        raise ValueError(f"Plan message of {len(data)} bytes is truncated")
    plan_id, step = struct.unpack_from(endian + "QQ", data, off)
    return int(plan_id), int(step)
