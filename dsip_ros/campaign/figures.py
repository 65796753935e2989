"""The campaign's figures (matplotlib, each as PNG and SVG).

- ``bars-<metric>-<demand>``: mean time loss and throughput per layout (one panel each) and
  density, a bar per controller with its 95 % interval;
- ``demand-<density>-<reading>``: time loss and throughput against the demand scale per layout,
  each controller's saturation point marked (a dotted line and a ring), where more than one
  scale ran;
- ``safety-<demand>``: gap violations, abrupt decelerations and SUMO collisions per setting and
  controller (mean per run with its interval);
- ``timeseries-L<layout>-<demand>``: the bridge's 10 s log (mean time loss and mean speed of the
  vehicles in the network) per density, the mean over seeds of each controller.
"""

from __future__ import annotations

import math
from pathlib import Path

from dsip_ros.campaign.report import SETTING, _controllers
from dsip_ros.campaign.spec import BASELINE
from dsip_ros.config import DENSITIES, demand_scale_text

LABELS = {"mean_time_loss_s": "mean time loss (s)", "throughput_veh_per_h": "throughput (veh/h)",
          "gap_violations": "gap violations", "abrupt_decelerations": "abrupt decelerations",
          "sumo_collisions": "SUMO collisions", "mean_speed_mps": "mean speed (m/s)"}
BAR_METRICS = ("mean_time_loss_s", "throughput_veh_per_h")
SAFETY_METRICS = ("gap_violations", "abrupt_decelerations", "sumo_collisions")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams["figure.constrained_layout.use"] = True     # titles and labels never overlap

    return plt


def _save(fig, path: Path) -> list[Path]:
    path.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for ext in ("png", "svg"):
        p = path.parent / f"{path.name}.{ext}"      # names hold dots (x0.5): no with_suffix
        fig.savefig(p, dpi=120, bbox_inches="tight")
        out.append(p)
    _plt().close(fig)
    return out


def _colors(controllers: list[str]) -> dict[str, str]:
    palette = ["tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive"]
    out, i = {}, 0
    for c in controllers:
        if c == BASELINE:
            out[c] = "tab:gray"
        else:
            out[c], i = palette[i % len(palette)], i + 1
    return out


def _demand(scale: float, reading: str, duration: float) -> str:
    return (f"x{demand_scale_text(scale)}" + ("-per-movement" if reading == "lanes-per-movement" else "")
            + f"-{duration:g}s")


def _title(scale: float, reading: str, duration: float) -> str:
    per = " per movement" if reading == "lanes-per-movement" else ""
    return f"demand x{demand_scale_text(scale)}{per}, {duration:g} s"


def _lines(long, metric: str):
    return long[long["metric"] == metric]


def _yerr(values) -> list[float]:
    return [0.0 if v is None or (isinstance(v, float) and math.isnan(v)) else float(v) for v in values]


def bars(long, controllers, colors, out: Path) -> list[Path]:
    files = []
    for (scale, reading, duration), g in long.groupby(["demand_scale", "demand_reading", "duration_s"]):
        layouts = sorted(set(g["layout"]))
        for metric in BAR_METRICS:
            m = _lines(g, metric)
            if m.empty:
                continue
            plt = _plt()
            fig, axes = plt.subplots(1, len(layouts), figsize=(max(5.5, 4.2 * len(layouts)), 3.4),
                                     squeeze=False)
            for ax, layout in zip(axes[0], layouts, strict=True):
                lm = m[m["layout"] == layout]
                dens = [d for d in DENSITIES if d in set(lm["density"])]
                width = 0.8 / max(1, len(controllers))
                for i, c in enumerate(controllers):
                    cm = lm[lm["controller"] == c].set_index("density")
                    here = [d for d in dens if d in cm.index]
                    xs = [dens.index(d) + (i - (len(controllers) - 1) / 2) * width for d in here]
                    if not here:
                        continue
                    ax.bar(xs, [cm.loc[d, "mean"] for d in here], width, color=colors[c], label=c,
                           yerr=_yerr([cm.loc[d, "ci_half_width"] for d in here]), capsize=3)
                ax.set_xticks(range(len(dens)), dens)
                ax.set_title(f"{layout}-lane")
                ax.set_ylabel(LABELS[metric])
            axes[0][0].legend(fontsize=8)
            fig.suptitle(f"{LABELS[metric]}, {_title(scale, reading, duration)} "
                         "(mean over seeds, 95 % CI)", fontsize=10)
            files += _save(fig, out / f"bars-{metric}-{_demand(scale, reading, duration)}")
    return files


def demand_curves(long, controllers, colors, saturation_points, out: Path) -> list[Path]:
    files = []
    for (density, reading, duration), g in long.groupby(["density", "demand_reading", "duration_s"]):
        if len(set(g["demand_scale"])) < 2:
            continue
        layouts = sorted(set(g["layout"]))
        plt = _plt()
        fig, axes = plt.subplots(2, len(layouts), figsize=(max(5.5, 4.2 * len(layouts)), 6.2), squeeze=False)
        for row, metric in enumerate(BAR_METRICS):
            m = _lines(g, metric)
            for ax, layout in zip(axes[row], layouts, strict=True):
                for c in controllers:
                    cm = m[(m["layout"] == layout) & (m["controller"] == c)].sort_values("demand_scale")
                    if cm.empty:
                        continue
                    ax.errorbar(cm["demand_scale"], cm["mean"], yerr=_yerr(cm["ci_half_width"]),
                                color=colors[c],
                                marker="o", ms=3, capsize=3, label=c)
                    sat = saturation_points.get((layout, density, reading, duration, c))
                    # a point only where a larger scale ran (and saturated)
                    if sat is not None and sat < cm["demand_scale"].max():
                        ax.axvline(sat, color=colors[c], ls=":", lw=1)
                        at = cm[cm["demand_scale"] == sat]
                        if not at.empty:
                            ax.plot([sat], [at["mean"].iloc[0]], "o", ms=9, mfc="none", color=colors[c])
                ax.set_title(f"{layout}-lane {density}")
                ax.set_xlabel(f"demand scale (x {density})")
                ax.set_ylabel(LABELS[metric])
        axes[0][0].legend(fontsize=8)
        fig.suptitle(f"against demand, {duration:g} s; dotted: saturation point (the largest scale with\n"
                     "fewer than 2 % of the vehicles due still waiting to enter)", fontsize=10)
        per_movement = "-per-movement" if reading == "lanes-per-movement" else ""
        name = f"demand-{density}{per_movement}-{duration:g}s"
        files += _save(fig, out / name)
    return files


def safety(long, controllers, colors, out: Path) -> list[Path]:
    files = []
    for (scale, reading, duration), g in long.groupby(["demand_scale", "demand_reading", "duration_s"]):
        present = [k for k in SAFETY_METRICS if k in set(g["metric"])]
        if not present:
            continue
        order = {d: i for i, d in enumerate(DENSITIES)}
        settings = sorted({(r.layout, r.density) for r in g.itertuples()}, key=lambda k: (k[0], order[k[1]]))
        plt = _plt()
        fig, axes = plt.subplots(1, len(present), figsize=(max(4.0, 0.6 * len(settings)) * len(present), 3.4),
                                 squeeze=False)
        width = 0.8 / max(1, len(controllers))
        for ax, metric in zip(axes[0], present, strict=True):
            m = _lines(g, metric)
            for i, c in enumerate(controllers):
                cm = m[m["controller"] == c]
                idx = {(r.layout, r.density): r for r in cm.itertuples()}
                here = [k for k in settings if k in idx]
                xs = [settings.index(k) + (i - (len(controllers) - 1) / 2) * width for k in here]
                ax.bar(xs, [idx[k].mean for k in here], width, color=colors[c], label=c,
                       yerr=_yerr([idx[k].ci_half_width for k in here]), capsize=2)
            ax.set_xticks(range(len(settings)), [f"{lay} {d}" for lay, d in settings], rotation=60,
                          fontsize=7)
            ax.set_title(LABELS[metric])
        axes[0][0].legend(fontsize=8)
        fig.suptitle(f"safety counts per run, {_title(scale, reading, duration)}", fontsize=10)
        files += _save(fig, out / f"safety-{_demand(scale, reading, duration)}")
    return files


def timeseries_plots(ts, controllers, colors, out: Path) -> list[Path]:
    files = []
    if ts is None or len(ts) == 0:
        return files
    for (layout, scale, reading, duration), g in ts.groupby(["layout", "demand_scale", "demand_reading",
                                                              "duration_s"]):
        dens = [d for d in DENSITIES if d in set(g["density"])]
        plt = _plt()
        fig, axes = plt.subplots(2, len(dens), figsize=(max(5.5, 3.6 * len(dens)), 5.6), squeeze=False)
        for col, density in enumerate(dens):
            for row, metric in enumerate(("mean_time_loss_s", "mean_speed_mps")):
                ax = axes[row][col]
                for c in controllers:
                    cg = g[(g["density"] == density) & (g["controller"] == c)]
                    if cg.empty:
                        continue
                    mean = cg.groupby("time_s")[metric].mean()
                    ax.plot(mean.index, mean.values, color=colors[c], label=c, lw=1.2)
                ax.set_title(f"{layout}-lane {density}", fontsize=9)
                ax.set_xlabel("simulated time (s)")
                ax.set_ylabel(LABELS[metric] + (" so far" if metric == "mean_time_loss_s" else ""))
        axes[0][0].legend(fontsize=8)
        fig.suptitle(f"vehicles in the network every 10 s, {_title(scale, reading, duration)} "
                     "(mean over seeds)", fontsize=10)
        files += _save(fig, out / f"timeseries-L{layout}-{_demand(scale, reading, duration)}")
    return files


def write_figures(df, long, out: Path, *, timeseries=None, saturation_points=None) -> list[Path]:
    """Every figure the results allow; returns the files written."""
    if long.empty:
        return []
    controllers = _controllers(df)
    colors = _colors(controllers)
    files = bars(long, controllers, colors, out)
    files += demand_curves(long, controllers, colors, saturation_points or {}, out)
    files += safety(long, controllers, colors, out)
    if timeseries is not None and len(timeseries):
        keys = [c for c in (*SETTING, "controller") if c in timeseries]
        ts = timeseries.merge(df[keys].drop_duplicates(), on=keys, how="inner")
        files += timeseries_plots(ts, controllers, colors, out)
    return files
