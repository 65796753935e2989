"""``SignalEnv``: a gymnasium-style environment (``reset``/``step``) over this project's scenarios.

One episode is one scenario (layout, density, demand scale, route seed) run for ``episode_s``
simulated seconds with SUMO at the scenario's 0.1 s step and the bridge's options. The agent
picks one of Table II's four green phases whenever its controller's decision is due; the
sequencer inserts amber and all-red on a switch. Between decisions SUMO runs on by itself
(``simulationStep`` to the next event), which is what makes training fit in minutes; the states
shown and the decision times are those of the bridge's step-by-step run.

Observation: the baseline's movement features, shape (12, n_features); reward: the baseline's
reward at the next decision; ``truncated`` at the end of the episode.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim_bridge.errors import SessionError
from sim_bridge.scenario import ScenarioSpec, controlled_links, generate_scenario
from sim_bridge.session import sumo_options
from sim_bridge.signals.core import N_MOVEMENTS, N_PHASES, MovementObservation, SignalController, SignalTiming
from sim_bridge.signals.driver import read_observation
from sim_bridge.signals.learned.baselines import baseline


@dataclass(frozen=True)
class EpisodeSpec:
    """The scenario of one episode."""

    density: str
    demand_scale: float
    seed: int


class SignalEnv:
    """One learned controller's environment at one layout (libsumo: one per process)."""

    n_actions = N_PHASES

    def __init__(self, name: str, layout: int, episode_s: float, *, cache_dir: Path | None = None) -> None:
        if not episode_s > 0:
            raise ValueError(f"episode_s must be > 0, got {episode_s}")
        self.baseline = baseline(name)
        self.layout = layout
        self.episode_s = float(episode_s)
        self.cache_dir = cache_dir
        self.observation_shape = (N_MOVEMENTS, self.baseline.n_features)
        self._sumo = None
        self._tmp: Path | None = None
        self._controller: SignalController | None = None
        self._steps = 0
        self._max_steps = 0
        self._step_s = 0.1
        self._lanes = 0

    # --- gymnasium-style API --------------------------------------------------------------
    def reset(self, episode: EpisodeSpec) -> tuple[np.ndarray, dict]:
        self.close()
        import libsumo

        spec = ScenarioSpec.from_layout(self.layout, density=episode.density, controller=self.baseline.name,
                                        seed=episode.seed, duration_s=self.episode_s,
                                        demand_scale=episode.demand_scale)
        files = generate_scenario(spec, self.cache_dir)
        self._tmp = Path(tempfile.mkdtemp(prefix="dsip-signal-env-"))
        try:
            libsumo.start(sumo_options(files, self._tmp / "tripinfo.xml", self._tmp / "sumo.log"))
        except Exception as exc:
            raise SessionError(f"SUMO failed to start for {episode}: {exc}") from exc
        self._sumo = libsumo
        plan = spec.signal_plan
        t = self.baseline.timing
        timing = SignalTiming(t.min_green_s, t.decision_interval_s, plan.amber_s, plan.all_red_s)
        self._lanes = spec.lanes_per_direction
        self._controller = SignalController(None, timing, controlled_links(files.net_file), self._lanes)
        self._step_s = spec.step_length_s
        self._steps = 0
        self._max_steps = round(self.episode_s / self._step_s)
        self._sumo.trafficlight.setRedYellowGreenState("C", self._controller.initial_state())
        self._advance()
        return self._features(), {"episode": episode}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._controller is None:
            raise SessionError("call reset() before step()")
        state = self._controller.decide(int(action))
        if state is not None:
            self._sumo.trafficlight.setRedYellowGreenState("C", state)
        self._advance()
        obs = self._current()
        reward = float(self.baseline.reward(obs))
        truncated = self._steps >= self._max_steps
        return self._features(), reward, False, truncated, {"time_s": self._steps * self._step_s}

    def close(self) -> None:
        if self._sumo is not None:
            try:
                self._sumo.close()
            finally:
                self._sumo = None
        self._controller = None
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    # --- internals ------------------------------------------------------------------------
    def _observe(self, phase: int) -> MovementObservation:
        return read_observation(self._sumo, self._lanes, phase, round(self._steps * self._step_s, 6))

    def _advance(self) -> None:
        """Run SUMO to the next due decision (or the episode's end)."""
        ctrl = self._controller
        while ctrl.awaiting is None and self._steps < self._max_steps:
            n = max(1, round(ctrl.sequencer.time_to_event_s() / self._step_s))
            target = min(self._steps + n, self._max_steps)
            self._sumo.simulationStep(round(target * self._step_s, 6))
            dt = (target - self._steps) * self._step_s
            self._steps = target
            state = ctrl.step(dt, self._observe)
            if state is not None:
                self._sumo.trafficlight.setRedYellowGreenState("C", state)

    def _current(self) -> MovementObservation:
        ctrl = self._controller
        return ctrl.awaiting if ctrl.awaiting is not None else self._observe(ctrl.sequencer.phase)

    def _features(self) -> np.ndarray:
        return self.baseline.features(self._current()).astype(np.float32)
