"""The learned signal controllers: networks, checkpoints (round trip, refusals), training and resume."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sim_bridge.signals.core import MOVEMENT_INDEX, N_MOVEMENTS, MovementObservation
from sim_bridge.signals.learned.baselines import BASELINES, baseline
from sim_bridge.signals.learned.checkpoint import (
    CheckpointError,
    default_checkpoint_path,
    load_network,
    load_policy,
    save_checkpoint,
)
from sim_bridge.signals.learned.dqn import TrainConfig, TrainingError, evaluate, train
from sim_bridge.signals.learned.env import EpisodeSpec, SignalEnv
from sim_bridge.signals.learned.models import build_network

torch.set_num_threads(1)


def observation(phase: int = 0, **vehicles: int) -> MovementObservation:
    vin = [0] * N_MOVEMENTS
    for key, n in vehicles.items():
        vin[MOVEMENT_INDEX[(key[0], key[1])]] = n
    return MovementObservation(0.0, phase, tuple(vin), tuple(vin), (0,) * 12, (1,) * 12, (1,) * 12)


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_networks_read_movement_features_and_score_four_phases(name):
    b = baseline(name)
    x = b.features(observation(2, NS=5, EL=3))
    assert x.shape == (12, b.n_features)
    assert x[MOVEMENT_INDEX[("E", "S")], -1] == 1.0 and x[MOVEMENT_INDEX[("N", "S")], -1] == 0.0
    q = build_network(name, b.n_features)(torch.from_numpy(x).unsqueeze(0))
    assert q.shape == (1, 4) and torch.isfinite(q).all()


def test_rewards_follow_the_papers():
    obs = observation(0, NS=10, SS=4, NR=7)
    # MPLight: minus the pressure of the signalled movements; CoLight: minus the queue
    assert baseline("mplight").reward(obs) == pytest.approx(-14 / 25)
    assert baseline("colight").reward(obs) == pytest.approx(-21 / 25)
    assert baseline("colight").timing.decision_interval_s == 10.0


def _saved(tmp_path: Path, name: str = "mplight", layout: int = 4) -> tuple[Path, torch.nn.Module]:
    net = build_network(name, 2)
    path = save_checkpoint(tmp_path / f"{name}.pt", name=name, layout=layout, n_features=2,
                           network_state=net.state_dict(), trained_on={"episodes": 1})
    return path, net


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_checkpoint_round_trip_gives_the_same_decisions(tmp_path, name):
    path, net = _saved(tmp_path, name)
    loaded, data = load_network(path, name, 4)
    x = torch.randn(16, 12, 2)
    with torch.no_grad():
        net.eval()
        assert torch.allclose(net(x), loaded(x))
    assert data["trained_on"] == {"episodes": 1} and data["layout"] == 4
    policy, timing = load_policy(name, 4, path=path)
    assert policy(observation(0, EL=9, WL=9)) in range(4) and timing == baseline(name).timing


def test_a_checkpoint_for_another_layout_is_refused_naming_file_and_command(tmp_path):
    path, _ = _saved(tmp_path, layout=4)
    with pytest.raises(CheckpointError) as err:
        load_network(path, "mplight", 6)
    assert str(path) in str(err.value) and "dsip train-baseline mplight --layout 6" in str(err.value)
    assert "trained for layout 4" in str(err.value)


def test_corrupt_missing_and_foreign_checkpoints_are_refused(tmp_path):
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"corrupt\.pt is not a readable checkpoint.*"
                                              r"dsip train-baseline colight --layout 4"):
        load_network(corrupt, "colight", 4)
    with pytest.raises(CheckpointError, match=r"no colight checkpoint .*missing\.pt.*dsip train-baseline"):
        load_network(tmp_path / "missing.pt", "colight", 4)
    path, _ = _saved(tmp_path, "mplight")
    with pytest.raises(CheckpointError, match="holds a 'mplight' controller, not colight"):
        load_network(path, "colight", 4)
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(CheckpointError, match="not a dsip-signal-baseline/1 checkpoint"):
        load_network(other, "mplight", 4)


def test_default_checkpoints_live_under_the_models_folder():
    assert default_checkpoint_path("mplight", 8).name == "mplight-layout8.pt"
    assert default_checkpoint_path("mplight", 8).parent.name == "models"


def test_env_decides_at_the_baselines_interval_with_amber_and_all_red(scenario_cache):
    env = SignalEnv("mplight", 4, 60.0, cache_dir=scenario_cache)
    try:
        obs, _ = env.reset(EpisodeSpec("MedD", 1.0, 1))
        assert obs.shape == (12, 2)
        times = []
        done = False
        k = 0
        while not done:
            obs, reward, _, done, info = env.step(k % 2)     # keep phase 0, then switch every time
            times.append(info["time_s"])
            k += 1
            assert reward <= 0.0
    finally:
        env.close()
    # the first decision at 10 s keeps the green (next at 20 s); each switch then adds 3 s amber and
    # 2 s all-red before the new green's 10 s minimum
    assert times[:3] == pytest.approx([20.0, 35.0, 50.0])


def test_training_config_is_checked():
    with pytest.raises(ValueError, match="seed 0 is kept for evaluation"):
        TrainConfig("mplight", 4, seed_base=0)
    with pytest.raises(ValueError, match="densities"):
        TrainConfig("mplight", 4, densities=("Rush",))
    with pytest.raises(ValueError, match="unknown learned controller"):
        TrainConfig("deeplight", 4)
    cfg = TrainConfig("mplight", 4, densities=("MinD", "MaxD"), demand_scales=(1.0,), route_seeds=2)
    assert [cfg.episode(k) for k in range(5)] == [
        EpisodeSpec("MinD", 1.0, 1), EpisodeSpec("MaxD", 1.0, 1), EpisodeSpec("MinD", 1.0, 2),
        EpisodeSpec("MaxD", 1.0, 2), EpisodeSpec("MinD", 1.0, 1)]


SHORT = dict(episode_s=150.0, densities=("HigD",), demand_scales=(1.0,), route_seeds=2, batch_size=16,
             target_sync=20, updates_per_decision=4, explore_fraction=0.5)


@pytest.mark.slow
def test_a_short_training_run_improves_the_reward(scenario_cache):
    cfg = TrainConfig("mplight", 4, episodes=8, **SHORT)
    untrained = build_network("mplight", 2)
    torch.manual_seed(0)
    result = train(cfg, cache_dir=scenario_cache)

    def greedy(net):
        return lambda obs: int(net(torch.from_numpy(obs).unsqueeze(0)).argmax(1).item())

    held_out = EpisodeSpec("HigD", 1.0, 0)
    with torch.no_grad():
        before = evaluate(greedy(untrained.eval()), "mplight", 4, held_out, 150.0, scenario_cache)
        after = evaluate(greedy(result.network), "mplight", 4, held_out, 150.0, scenario_cache)
    assert after > before, (before, after)
    assert len(result.history) == 8 and all(np.isfinite(h.mean_reward) for h in result.history)


class _Crash(RuntimeError):
    pass


def test_a_crashed_training_run_resumes_from_its_last_saved_state(tmp_path, scenario_cache):
    cfg = TrainConfig("mplight", 4, episodes=3, save_every=1, **{**SHORT, "episode_s": 40.0})
    resume = tmp_path / "state.pt"

    def crash_after_two(rec):
        if rec.episode == 1:
            raise _Crash

    with pytest.raises(_Crash):
        train(cfg, resume_file=resume, on_episode=crash_after_two, cache_dir=scenario_cache)
    # episode 2 ended (index 1) but the crash came before its save: the state holds episode 1
    result = train(cfg, resume_file=resume, cache_dir=scenario_cache)
    assert result.resumed_from == 1
    assert [h.episode for h in result.history] == [0, 1, 2]
    with pytest.raises(TrainingError, match="other settings"):
        train(TrainConfig("mplight", 4, episodes=4, save_every=1, **{**SHORT, "episode_s": 40.0}),
              resume_file=resume, cache_dir=scenario_cache)
    resume.write_bytes(b"garbage")
    with pytest.raises(TrainingError, match="cannot resume"):
        train(cfg, resume_file=resume, cache_dir=scenario_cache)
