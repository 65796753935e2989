"""Checkpoints of the learned controllers: saving, checking and loading.

A checkpoint is a ``torch.save`` dict (read back with ``weights_only=True``): ``format``, the
controller's ``name``, the ``layout`` it was trained for, the network's input width, its
weights, and ``trained_on`` (densities, demand scales, seeds, episodes, episode length, wall time,
final reward). The shipped ones live in ``sim_bridge/signals/models/<name>-layout<L>.pt`` with
a model card beside each (``.md``) and are loaded by default. One that is missing, unreadable,
of another format, for another controller or for another layout is refused with
``CheckpointError``, which names the file and the command that rebuilds it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

FORMAT = "dsip-signal-baseline/1"
MODELS_DIR = Path(__file__).resolve().parents[1] / "models"


class CheckpointError(ValueError):
    """A checkpoint that cannot serve the asked controller and layout."""


def first_line(exc: BaseException, limit: int = 200) -> str:
    """The first line of an exception's text, shortened (torch's load errors run to paragraphs)."""
    text = str(exc).strip().splitlines()
    return text[0][:limit] if text else ""


def default_checkpoint_path(name: str, layout: int) -> Path:
    return MODELS_DIR / f"{name}-layout{layout}.pt"


def rebuild_command(name: str, layout: int) -> str:
    return f"dsip train-baseline {name} --layout {layout}"


def save_checkpoint(path: Path, *, name: str, layout: int, n_features: int, network_state: dict,
                    trained_on: dict[str, Any]) -> Path:
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": FORMAT, "name": name, "layout": int(layout), "n_features": int(n_features),
                "network": {k: v.detach().cpu() for k, v in network_state.items()},
                "trained_on": dict(trained_on)}, tmp)
    tmp.replace(path)
    return path


def read_checkpoint(path: Path, name: str, layout: int) -> dict:
    """The checkpoint's dict, checked to serve ``name`` at ``layout``; CheckpointError otherwise."""
    import torch

    path = Path(path)
    fix = f"rebuild it with `{rebuild_command(name, layout)}`"
    if not path.is_file():
        raise CheckpointError(f"no {name} checkpoint for layout {layout} at {path}: {fix}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:   # torch raises pickle, zip and runtime errors for a damaged file
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(exc).__name__}: "
                              f"{first_line(exc)}); {fix}") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise CheckpointError(f"{path} is not a {FORMAT} checkpoint (format {got!r}); {fix}")
    if data.get("name") != name:
        raise CheckpointError(f"{path} holds a {data.get('name')!r} controller, not {name}; {fix}")
    if data.get("layout") != layout:
        raise CheckpointError(f"{path} was trained for layout {data.get('layout')}, not layout {layout}; "
                              f"{fix}")
    return data


def load_network(path: Path, name: str, layout: int):
    """The checkpoint's network (eval mode) and its dict; CheckpointError when it does not fit."""
    from sim_bridge.signals.learned.models import build_network

    data = read_checkpoint(path, name, layout)
    net = build_network(name, int(data["n_features"]))
    try:
        net.load_state_dict(data["network"])
    except (RuntimeError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{path}: its weights do not fit the {name} network ({exc}); "
                              f"rebuild it with `{rebuild_command(name, layout)}`") from exc
    net.eval()
    return net, data


def greedy_policy(net, features: Callable) -> Callable:
    """obs -> the phase of the largest Q value."""
    import numpy as np
    import torch

    def policy(obs) -> int:
        with torch.no_grad():
            q = net(torch.from_numpy(np.asarray(features(obs), dtype=np.float32)).unsqueeze(0))
        return int(q.argmax(dim=1).item())

    return policy


def load_policy(name: str, layout: int, *, path: Path | str | None = None):
    """(policy, SignalTiming) of the learned controller ``name`` for ``layout``."""
    import torch

    from sim_bridge.signals.learned.baselines import baseline

    torch.set_num_threads(1)     # a 4-phase decision every 10 s: one thread, beside the simulation
    b = baseline(name)
    file = Path(path) if path is not None else default_checkpoint_path(name, layout)
    net, _ = load_network(file, name, layout)
    return greedy_policy(net, b.features), b.timing
