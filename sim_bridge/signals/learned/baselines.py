"""State, reward and decision timing of each learned controller, after its paper.

Every network reads movement-level input: one row of features per movement (the 12 of
``core.MOVEMENT_KEYS``), the last feature saying whether the movement is green in the current
phase, so the same network shape fits every layout; counts are divided by the movement's lanes
and by ``LANE_VEHICLES`` (about the vehicles one 200 m lane holds). A checkpoint is still trained
for one layout and refused for another (``checkpoint``): queues and saturation differ by layout.

- MPLight (Chen et al., "Toward A Thousand Lights: Decentralized Deep Reinforcement Learning for
  Large-Scale Traffic Signal Control", AAAI 2020): state = current phase + pressure of each
  movement; reward = minus the intersection's pressure; FRAP's phase competition as the Q
  network; one DQN shared by all intersections (one here). Actions every 10 s.
- CoLight (Wei et al., "CoLight: Learning Network-level Cooperation for Traffic Signal Control",
  CIKM 2019): state = current phase + vehicles on each incoming lane (here per movement); reward =
  minus the queue length; graph attention over the intersection and its neighbours. An isolated
  intersection has no neighbours: the attention runs over a neighbourhood of the intersection
  alone (its weight is then 1), so CoLight is its observation embedding, the attention layer and
  the Q head. Actions every 10 s.

Adapted to this project for every one: Table II's four phases with its 3 s amber and 2 s
all-red after every switch (the papers use 5 s yellow or none), right turns uncontrolled and
outside the action; SUMO at 0.1 s steps, decisions at multiples of it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim_bridge.signals.core import (
    N_MOVEMENTS,
    PHASE_MOVEMENTS,
    MovementObservation,
    SignalTiming,
    intersection_pressure,
    queue_length,
)

LANE_VEHICLES = 25.0


def _green_flags(obs: MovementObservation) -> np.ndarray:
    flags = np.zeros(N_MOVEMENTS, dtype=np.float32)
    flags[list(PHASE_MOVEMENTS[obs.phase])] = 1.0
    return flags


def _per_lane(counts, lanes) -> np.ndarray:
    return np.asarray(counts, dtype=np.float32) / np.asarray(lanes, dtype=np.float32) / LANE_VEHICLES


def pressure_features(obs: MovementObservation) -> np.ndarray:
    """(12, 2): movement pressure (in per lane minus out per lane), green flag."""
    pressure = _per_lane(obs.vehicles_in, obs.lanes_in) - _per_lane(obs.vehicles_out, obs.lanes_out)
    return np.stack([pressure, _green_flags(obs)], axis=1)


def vehicle_features(obs: MovementObservation) -> np.ndarray:
    """(12, 2): vehicles of the movement on its approach per lane, green flag."""
    return np.stack([_per_lane(obs.vehicles_in, obs.lanes_in), _green_flags(obs)], axis=1)


def queue_features(obs: MovementObservation) -> np.ndarray:
    """(12, 2): halting vehicles of the movement per lane, green flag."""
    return np.stack([_per_lane(obs.halting_in, obs.lanes_in), _green_flags(obs)], axis=1)


def pressure_reward(obs: MovementObservation) -> float:
    return -intersection_pressure(obs) / LANE_VEHICLES


def queue_reward(obs: MovementObservation) -> float:
    return -queue_length(obs) / LANE_VEHICLES


@dataclass(frozen=True)
class Baseline:
    name: str
    paper: str
    features: Callable[[MovementObservation], np.ndarray]
    reward: Callable[[MovementObservation], float]
    timing: SignalTiming          # amber and all-red come from the scenario's plan
    n_features: int = 2


BASELINES: dict[str, Baseline] = {
    "mplight": Baseline("mplight", "Chen et al., AAAI 2020 (MPLight)", pressure_features, pressure_reward,
                        SignalTiming(min_green_s=10.0, decision_interval_s=10.0)),
    "colight": Baseline("colight", "Wei et al., CIKM 2019 (CoLight)", vehicle_features, queue_reward,
                        SignalTiming(min_green_s=10.0, decision_interval_s=10.0)),
}


def baseline(name: str) -> Baseline:
    try:
        return BASELINES[name]
    except KeyError:
        raise ValueError(f"unknown learned controller {name!r}: choose one of "
                         f"{', '.join(BASELINES)}") from None
