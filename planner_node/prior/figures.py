"""Figures for the model card: sampled trajectories over their reference paths (matplotlib, Agg)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from planner_node.sampling import SampleResult, VehicleQuery


def plot_samples(
    panels: Sequence[tuple[str, Sequence[VehicleQuery], SampleResult]],
    path: Path | str,
    *,
    max_vehicles: int = 24,
) -> Path:
    """One panel per (title, queries, result): reference paths (grey), samples (colour), goals (x),
    disks (red circles)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 5), dpi=100, squeeze=False)
    for ax, (title, queries, result) in zip(axes[0], panels, strict=True):
        for i, q in enumerate(queries[:max_vehicles]):
            ref = np.asarray(q.reference_path_xy_m)
            ax.plot(ref[:, 0], ref[:, 1], color="0.8", lw=0.8, zorder=1)
            xy = result.best_xy_m[i]
            ax.plot(xy[:, 0], xy[:, 1], lw=1.2, zorder=2)
            ax.plot(xy[:, 0], xy[:, 1], ".", ms=1.5, color="k", zorder=3)
            ax.plot(*q.goal_xy_m, "x", color="k", ms=4, zorder=4)
            for d in q.disks:
                ax.add_patch(plt.Circle(d.center_xy_m, d.radius_m, color="r", fill=False, lw=0.8))
        pts = np.concatenate([result.best_xy_m[: min(len(queries), max_vehicles)].reshape(-1, 2)])
        lo, hi = pts.min(axis=0) - 10, pts.max(axis=0) + 10
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
