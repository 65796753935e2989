"""``dsip train-baseline NAME --layout L``: train a learned signal controller (mplight, colight)
and write its checkpoint, model card and learning curve.

Trains on every density of Table I and the demand scales asked (``--demand-scales``), with fixed
route and learner seeds (``sim_bridge.signals.learned.dqn``). Writes ``OUT.pt`` (default: the
shipped ``sim_bridge/signals/models/NAME-layoutL.pt``, loaded by ``dsip run --controller NAME``),
``OUT.md`` (the model card) and ``OUT.png`` (reward per episode). The training state goes to
``OUT.training.pt`` every few episodes: a stopped or crashed run started again with the same
options goes on from there (``--restart`` starts over); it is removed once the run is complete.
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

from dsip_ros.config import LEARNED_CONTROLLERS


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("train-baseline", help="train a learned signal controller for one layout")
    p.add_argument("name", choices=LEARNED_CONTROLLERS, help="the controller to train")
    p.add_argument("--layout", type=int, choices=(4, 6, 8), required=True,
                   help="two-way lanes of the layout (a checkpoint serves that layout only)")
    p.add_argument("--episodes", type=int, default=None, metavar="N", help="default 40")
    p.add_argument("--episode-s", type=float, default=None, metavar="S",
                   help="simulated seconds per episode; default 500")
    p.add_argument("--demand-scales", type=float, nargs="+", default=None, metavar="X",
                   help="multipliers on Table I's densities to train on; default 0.75 1")
    p.add_argument("--seed", type=int, default=0, help="learner seed (the route seeds are 1..3); default 0")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.pt",
                   help="default sim_bridge/signals/models/NAME-layoutL.pt (the shipped checkpoint)")
    p.add_argument("--restart", action="store_true", help="ignore a saved training state and start over")
    p.add_argument("--no-progress", action="store_true", help="a line per episode instead of the bar")
    p.set_defaults(func=run)


def _config(args: argparse.Namespace):
    from sim_bridge.signals.learned.dqn import TrainConfig

    extra = {}
    if args.episodes is not None:
        extra["episodes"] = args.episodes
    if args.episode_s is not None:
        extra["episode_s"] = args.episode_s
    if args.demand_scales is not None:
        extra["demand_scales"] = tuple(args.demand_scales)
    return TrainConfig(args.name, args.layout, seed=args.seed, **extra)


def run(args: argparse.Namespace) -> int:
    from dsip_ros.cli import CliError
    from sim_bridge.signals.learned.checkpoint import default_checkpoint_path
    from sim_bridge.signals.learned.dqn import TrainingError

    try:
        config = _config(args)
    except ValueError as exc:
        raise CliError(f"bad training option: {exc}") from exc
    out = args.out or default_checkpoint_path(args.name, args.layout)
    resume = out.with_name(out.stem + ".training.pt")
    if args.restart:
        resume.unlink(missing_ok=True)
    elif resume.exists():
        print(f"resuming from {resume} (--restart starts over)")
    try:
        result = _train_with_progress(config, resume, show_bar=not args.no_progress)
    except TrainingError as exc:
        raise CliError(str(exc)) from exc
    files = write_outputs(config, result, out)
    resume.unlink(missing_ok=True)
    print(f"wrote {', '.join(str(f) for f in files)} ({result.wall_s:.0f} s of training"
          + (f", resumed at episode {result.resumed_from}" if result.resumed_from else "") + ")")
    return 0


def _train_with_progress(config, resume: Path, *, show_bar: bool):
    import sys

    from sim_bridge.signals.learned.dqn import train

    if not (show_bar and sys.stderr.isatty()):
        def line(rec) -> None:
            print(f"episode {rec.episode + 1}/{config.episodes} {rec.density} x{rec.demand_scale:g} "
                  f"seed {rec.seed}: mean reward {rec.mean_reward:.3f} (epsilon {rec.epsilon:.2f}, "
                  f"{rec.wall_s:.1f} s)", flush=True)
        return train(config, resume_file=resume, on_episode=line)
    from rich import progress as rp

    columns = (rp.TextColumn("[bold]{task.description}"), rp.BarColumn(), rp.MofNCompleteColumn(),
               rp.TextColumn("episodes"), rp.TimeElapsedColumn(), rp.TimeRemainingColumn(),
               rp.TextColumn("{task.fields[last]}"))
    with rp.Progress(*columns, transient=False) as bar:
        task = bar.add_task(f"{config.name} layout {config.layout}", total=config.episodes, last="")

        def advance(rec) -> None:
            bar.update(task, completed=rec.episode + 1,
                       last=f"{rec.density} x{rec.demand_scale:g}: reward {rec.mean_reward:.3f} "
                            f"eps {rec.epsilon:.2f}")
        return train(config, resume_file=resume, on_episode=advance)


def final_reward(config, history) -> float:
    """Mean of the last round of episodes (one per density and scale), per decision."""
    n = len(config.densities) * len(config.demand_scales)
    last = history[-n:]
    return sum(h.mean_reward for h in last) / max(1, len(last))


def write_outputs(config, result, out: Path) -> list[Path]:
    from dsip_ros.provenance import provenance
    from sim_bridge.signals.learned.baselines import baseline
    from sim_bridge.signals.learned.checkpoint import save_checkpoint

    b = baseline(config.name)
    reward = final_reward(config, result.history)
    trained_on = {**config.to_json_dict(), "wall_s": round(result.wall_s, 1), "final_reward": reward,
                  "source_revision": provenance().get("source_revision", "unknown"),
                  "history": [[h.episode, h.density, h.demand_scale, h.seed, h.mean_reward]
                              for h in result.history]}
    ckpt = save_checkpoint(out, name=config.name, layout=config.layout, n_features=b.n_features,
                           network_state=result.network.state_dict(), trained_on=trained_on)
    png = out.with_suffix(".png")
    _plot(config, result.history, png)
    card = out.with_suffix(".md")
    card.write_text(model_card(config, result, ckpt, reward))
    return [ckpt, card, png]


def _plot(config, history, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, density in enumerate(config.densities):
        for j, scale in enumerate(config.demand_scales):
            pts = [(h.episode + 1, h.mean_reward) for h in history
                   if h.density == density and h.demand_scale == scale]
            if pts:
                ax.plot(*zip(*pts, strict=True), marker="o", ms=3, lw=1, color=colors[i % len(colors)],
                        ls=("-", "--", ":", "-.")[j % 4], label=f"{density} x{scale:g}")
    ax.set_xlabel("episode")
    ax.set_ylabel("mean reward per decision")
    ax.set_title(f"{config.name}, layout {config.layout}: training reward by density and demand scale")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def model_card(config, result, ckpt: Path, reward: float) -> str:
    from sim_bridge.signals.learned.baselines import baseline

    b = baseline(config.name)
    digest = hashlib.sha256(ckpt.read_bytes()).hexdigest()[:16]
    size_kb = ckpt.stat().st_size / 1024
    first = [h for h in result.history[: len(config.densities) * len(config.demand_scales)]]
    first_reward = sum(h.mean_reward for h in first) / max(1, len(first))
    opts = f"--episodes {config.episodes} --episode-s {config.episode_s:g} --demand-scales " + " ".join(
        f"{x:g}" for x in config.demand_scales) + f" --seed {config.seed}"
    return f"""# Model card: `{ckpt.name}`, {config.name} for layout {config.layout}

- controller: {config.name}, {b.paper}; state, reward and network in
  `sim_bridge/signals/learned/baselines.py` and `models.py`
- file: `{ckpt.name}` ({size_kb:.0f} kB, sha256 prefix `{digest}`), format `dsip-signal-baseline/1`
- loads with: `dsip run --controller {config.name} --layout {config.layout}` (and
  `python -m sim_bridge.offline`); a missing, corrupt or other-layout file is refused, naming the
  file and the command below
- reproduce: `dsip train-baseline {config.name} --layout {config.layout} {opts}`
- trained: {result.wall_s:.0f} s wall, torch with 1 thread

## Data

{config.episodes} episodes of {config.episode_s:g} simulated s on layout {config.layout}, cycling through
densities {', '.join(config.densities)} x demand scales {', '.join(f'{x:g}' for x in config.demand_scales)}
with route seeds {config.seed_base}..{config.seed_base + config.route_seeds - 1} (seed 0, the evaluation
seed, is never trained on). SUMO at 0.1 s, Table II's four phases, 3 s amber + 2 s all-red; a decision
every {b.timing.decision_interval_s:g} s after a {b.timing.min_green_s:g} s minimum green.

## Training

Double DQN, gamma {config.gamma}, Adam lr {config.learning_rate:g}, batch {config.batch_size}, replay
{config.buffer_size}, target copy every {config.target_sync} updates, {config.updates_per_decision} updates
per decision, epsilon {config.epsilon_start:g} -> {config.epsilon_end:g} over the first
{config.explore_fraction:.0%} of the episodes; learner seed {config.seed}.

## Result

Mean reward per decision over the first round of episodes (one per density and scale) {first_reward:.3f},
over the last round (final reward) {reward:.3f}. Learning curve: `{ckpt.with_suffix('.png').name}`.
Traffic figures (time loss, depart delay, throughput against fixed-time) are in docs/baselines.md.
"""
