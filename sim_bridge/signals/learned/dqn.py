"""DQN training of a learned signal controller over ``SignalEnv`` episodes.

Double DQN (online net picks, target net values the next action) with a Huber loss, a replay
buffer, a target network copied every ``target_sync`` updates and an epsilon-greedy schedule
falling linearly to ``epsilon_end`` over the first ``explore_fraction`` of the episodes. The
episodes cycle through every (density, demand scale) of the config in a fixed order, with route
seeds ``seed_base + k`` for a few k (seed 0, the evaluation seed, is not among them), so a run is
reproducible from its config. Every ``save_every`` episodes the whole training state (networks,
optimiser, replay buffer, random states, learning curve) goes to a resume file; a crashed or
stopped run picks up from there.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dsip_ros.config import DENSITIES
from sim_bridge.signals.learned.baselines import baseline
from sim_bridge.signals.learned.checkpoint import first_line
from sim_bridge.signals.learned.env import EpisodeSpec, SignalEnv

RESUME_FORMAT = "dsip-signal-training/1"


class TrainingError(ValueError):
    """A training run that cannot start or resume as asked."""


@dataclass(frozen=True)
class TrainConfig:
    name: str
    layout: int
    episodes: int = 40
    episode_s: float = 500.0
    densities: tuple[str, ...] = DENSITIES
    demand_scales: tuple[float, ...] = (0.75, 1.0)
    route_seeds: int = 3            # route seeds seed_base .. seed_base + route_seeds - 1
    seed_base: int = 1
    seed: int = 0                   # torch / numpy seed of the learner
    gamma: float = 0.8
    learning_rate: float = 1e-3
    batch_size: int = 64
    buffer_size: int = 20000
    target_sync: int = 100
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    explore_fraction: float = 0.6
    updates_per_decision: int = 2
    save_every: int = 5

    def __post_init__(self) -> None:
        baseline(self.name)
        if self.layout not in (4, 6, 8):
            raise ValueError(f"layout must be 4, 6 or 8, got {self.layout!r}")
        for key in ("episodes", "route_seeds", "batch_size", "buffer_size", "target_sync",
                    "updates_per_decision", "save_every"):
            value = getattr(self, key)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"{key} must be a positive integer, got {value!r}")
        if not (isinstance(self.seed_base, int) and self.seed_base >= 1):
            raise ValueError(f"seed_base must be >= 1 (seed 0 is kept for evaluation), "
                             f"got {self.seed_base!r}")
        if not (math.isfinite(self.episode_s) and self.episode_s >= 30):
            raise ValueError(f"episode_s must be >= 30 simulated seconds, got {self.episode_s}")
        unknown = [d for d in self.densities if d not in DENSITIES]
        if not self.densities or unknown:
            raise ValueError(f"densities must be some of {', '.join(DENSITIES)}, got {list(self.densities)}")
        if not self.demand_scales or not all(0.05 <= x <= 2.0 for x in self.demand_scales):
            raise ValueError(f"demand_scales must be within 0.05..2, got {list(self.demand_scales)}")
        for key in ("gamma", "epsilon_start", "epsilon_end", "explore_fraction"):
            value = getattr(self, key)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{key} must be within 0..1, got {value}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")

    def episode(self, k: int) -> EpisodeSpec:
        """Episode k's scenario: the (density, scale) pairs in turn, a new route seed each round."""
        pairs = list(itertools.product(self.densities, self.demand_scales))
        density, scale = pairs[k % len(pairs)]
        return EpisodeSpec(density, float(scale), self.seed_base + (k // len(pairs)) % self.route_seeds)

    def epsilon(self, k: int) -> float:
        span = max(1.0, self.explore_fraction * self.episodes)
        frac = min(1.0, k / span)
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)

    def to_json_dict(self) -> dict:
        d = asdict(self)
        d["densities"], d["demand_scales"] = list(self.densities), list(self.demand_scales)
        return d


@dataclass
class EpisodeRecord:
    episode: int
    density: str
    demand_scale: float
    seed: int
    epsilon: float
    mean_reward: float
    decisions: int
    wall_s: float


@dataclass
class TrainResult:
    network: object
    history: list[EpisodeRecord] = field(default_factory=list)
    wall_s: float = 0.0
    resumed_from: int = 0


class _Replay:
    def __init__(self, size: int, shape: tuple[int, int]) -> None:
        self.obs = np.zeros((size, *shape), np.float32)
        self.next_obs = np.zeros((size, *shape), np.float32)
        self.action = np.zeros(size, np.int64)
        self.reward = np.zeros(size, np.float32)
        self.done = np.zeros(size, np.float32)
        self.n = 0
        self.pos = 0

    def add(self, o, a, r, o2, done) -> None:
        i = self.pos
        self.obs[i], self.action[i], self.reward[i], self.next_obs[i], self.done[i] = o, a, r, o2, done
        self.pos = (i + 1) % len(self.reward)
        self.n = min(self.n + 1, len(self.reward))

    def sample(self, rng: np.random.Generator, batch: int):
        idx = rng.integers(0, self.n, size=batch)
        return self.obs[idx], self.action[idx], self.reward[idx], self.next_obs[idx], self.done[idx]

    def state(self) -> dict:
        import torch

        return {"obs": torch.from_numpy(self.obs[: self.n].copy()),
                "next_obs": torch.from_numpy(self.next_obs[: self.n].copy()),
                "action": torch.from_numpy(self.action[: self.n].copy()),
                "reward": torch.from_numpy(self.reward[: self.n].copy()),
                "done": torch.from_numpy(self.done[: self.n].copy()), "pos": self.pos}

    def load(self, state: dict) -> None:
        n = len(state["reward"])
        for key in ("obs", "next_obs", "action", "reward", "done"):
            getattr(self, key)[:n] = state[key].numpy()
        self.n, self.pos = n, int(state["pos"])


def train(config: TrainConfig, *, resume_file: Path | None = None,
          on_episode: Callable[[EpisodeRecord], None] | None = None,
          cache_dir: Path | None = None) -> TrainResult:
    """Train ``config.name`` for ``config.layout``; with ``resume_file`` save the training state
    there every ``save_every`` episodes and continue from it when it holds this config's run."""
    import torch
    import torch.nn.functional as F

    from sim_bridge.signals.learned.models import build_network

    torch.set_num_threads(1)
    b = baseline(config.name)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    net = build_network(config.name, b.n_features)
    target = build_network(config.name, b.n_features)
    target.load_state_dict(net.state_dict())
    optim = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    env = SignalEnv(config.name, config.layout, config.episode_s, cache_dir=cache_dir)
    replay = _Replay(config.buffer_size, env.observation_shape)
    history: list[EpisodeRecord] = []
    updates = 0
    start = 0
    wall_before = 0.0
    if resume_file is not None and Path(resume_file).exists():
        state = _read_resume(Path(resume_file), config)
        net.load_state_dict(state["network"])
        target.load_state_dict(state["target"])
        optim.load_state_dict(state["optimizer"])
        replay.load(state["replay"])
        history = [EpisodeRecord(**h) for h in state["history"]]
        updates, start, wall_before = int(state["updates"]), int(state["episode"]), float(state["wall_s"])
        torch.set_rng_state(state["torch_rng"])
        rng.bit_generator.state = state["numpy_rng"]
    t_start = time.perf_counter()
    try:
        for k in range(start, config.episodes):
            t0 = time.perf_counter()
            ep = config.episode(k)
            eps = config.epsilon(k)
            obs, _ = env.reset(ep)
            rewards = []
            done = False
            while not done:
                if rng.random() < eps:
                    action = int(rng.integers(0, env.n_actions))
                else:
                    with torch.no_grad():
                        action = int(net(torch.from_numpy(obs).unsqueeze(0)).argmax(1).item())
                obs2, reward, terminated, truncated, _ = env.step(action)
                done = terminated or truncated
                replay.add(obs, action, reward, obs2, float(terminated))
                rewards.append(reward)
                obs = obs2
                if replay.n >= config.batch_size:
                    for _ in range(config.updates_per_decision):
                        o, a, r, o2, d = (torch.from_numpy(x) for x in replay.sample(rng, config.batch_size))
                        q = net(o).gather(1, a.unsqueeze(1)).squeeze(1)
                        with torch.no_grad():
                            best = net(o2).argmax(1, keepdim=True)
                            y = r + config.gamma * (1.0 - d) * target(o2).gather(1, best).squeeze(1)
                        loss = F.smooth_l1_loss(q, y)
                        optim.zero_grad()
                        loss.backward()
                        torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
                        optim.step()
                        updates += 1
                        if updates % config.target_sync == 0:
                            target.load_state_dict(net.state_dict())
            record = EpisodeRecord(k, ep.density, ep.demand_scale, ep.seed, eps,
                                   float(np.mean(rewards)) if rewards else float("nan"), len(rewards),
                                   time.perf_counter() - t0)
            history.append(record)
            if on_episode is not None:
                on_episode(record)
            done_all = k + 1 == config.episodes
            if resume_file is not None and ((k + 1) % config.save_every == 0 or done_all):
                _write_resume(Path(resume_file), {
                    "format": RESUME_FORMAT, "config": config.to_json_dict(), "episode": k + 1,
                    "network": net.state_dict(), "target": target.state_dict(),
                    "optimizer": optim.state_dict(), "replay": replay.state(),
                    "history": [asdict(h) for h in history], "updates": updates,
                    "wall_s": wall_before + time.perf_counter() - t_start,
                    "torch_rng": torch.get_rng_state(), "numpy_rng": rng.bit_generator.state})
    finally:
        env.close()
    net.eval()
    return TrainResult(network=net, history=history, wall_s=wall_before + time.perf_counter() - t_start,
                       resumed_from=start)


def _write_resume(path: Path, state: dict) -> None:
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def _read_resume(path: Path, config: TrainConfig) -> dict:
    import torch

    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise TrainingError(f"cannot resume from {path} ({type(exc).__name__}: {first_line(exc)}); "
                            "delete it or pass --restart") from exc
    if not isinstance(state, dict) or state.get("format") != RESUME_FORMAT:
        raise TrainingError(f"{path} is not a training state ({RESUME_FORMAT}); delete it or pass --restart")
    if state.get("config") != config.to_json_dict():
        raise TrainingError(f"{path} holds a run with other settings ({state.get('config')}); delete it, "
                            "pass --restart, or repeat that run's options")
    return state


def evaluate(policy: Callable, name: str, layout: int, episode: EpisodeSpec, episode_s: float,
             cache_dir: Path | None = None) -> float:
    """Mean reward per decision of ``policy`` (features -> phase) over one episode."""
    env = SignalEnv(name, layout, episode_s, cache_dir=cache_dir)
    try:
        obs, _ = env.reset(episode)
        rewards, done = [], False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            rewards.append(reward)
            done = terminated or truncated
    finally:
        env.close()
    return float(np.mean(rewards))
