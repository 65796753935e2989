"""The campaign summary: per setting and controller the mean over seeds with its 95 % interval,
the difference to the fixed-time signal of the same setting (paired by seed) and the seeds.

A setting is (layout, density, demand scale, demand reading, duration). ``summary`` gives the
long table (one line per setting, controller and metric; ``summary.csv``), ``markdown`` the
tables a person reads (``summary.md``): one per main figure, the safety counts, the planner's
figures, each controller's layout x density grid against the signal (bold where it is better on
throughput, time loss, depart delay and total delay alike, as the README's cells), and the
saturation points. Rows of different commits are refused unless asked for (``check_commits``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from dsip_ros.campaign.spec import BASELINE
from dsip_ros.campaign.stats import Estimate, mean_ci, paired_difference
from dsip_ros.config import DENSITIES, demand_scale_text

SETTING = ("layout", "density", "demand_scale", "demand_reading", "duration_s")
SATURATION_SHARE = 0.02      # saturated: 2 % or more of the vehicles due still waiting to enter


@dataclass(frozen=True)
class Metric:
    key: str
    label: str
    fmt: str = "{:.2f}"
    better: str | None = None         # "lower" or "higher": which way is better


MAIN = (
    Metric("mean_time_loss_s", "mean time loss s", better="lower"),
    Metric("throughput_veh_per_h", "throughput veh/h", "{:.0f}", better="higher"),
    Metric("mean_total_delay_s", "mean total delay s", better="lower"),
    Metric("mean_depart_delay_s", "mean depart delay s (departed)", better="lower"),
    Metric("mean_depart_delay_incl_waiting_s", "mean depart delay s (incl. waiting to enter)",
           better="lower"),
    Metric("mean_speed_mps", "mean speed m/s", better="higher"),
    Metric("stops_per_vehicle", "stops per vehicle", better="lower"),
    Metric("waiting_share", "share of the vehicles due still waiting to enter", "{:.3f}", better="lower"),
)
SAFETY = (
    Metric("gap_violations", "gap violations", "{:.1f}", better="lower"),
    Metric("abrupt_decelerations", "abrupt decelerations", "{:.1f}", better="lower"),
    Metric("sumo_collisions", "SUMO collisions", "{:.1f}", better="lower"),
    Metric("sumo_emergency_braking_warnings", "SUMO emergency-braking warnings", "{:.1f}", better="lower"),
    Metric("min_gap_m", "min gap m", better="higher"),
)
PLANNER = (
    Metric("planner_latency_ms.p50", "planner p50 ms", "{:.0f}"),
    Metric("planner_latency_ms.p99", "planner p99 ms", "{:.0f}"),
    Metric("fallbacks", "fallbacks", "{:.0f}"),
    Metric("planner.unresolved_vehicles", "unresolved vehicles", "{:.0f}"),
    Metric("planner.period_overruns", "queries past the period", "{:.0f}"),
    Metric("planner.diffusion_share", "diffusion share", "{:.2f}"),
    Metric("wall_time_s", "wall time s", "{:.0f}"),
)
# the four figures of the README's cells: better on all four is bold
FOUR = ("throughput_veh_per_h", "mean_time_loss_s", "mean_depart_delay_s", "mean_total_delay_s")


class ReportError(ValueError):
    """Results that cannot be summarised as asked (mixed commits, duplicate rows, no rows)."""


def combine(frames: Sequence):
    """Several results tables as one; ReportError for a setting, controller and seed given twice."""
    import pandas as pd

    df = pd.concat(list(frames), ignore_index=True) if len(frames) > 1 else frames[0]
    if df.empty:
        raise ReportError("the results have no rows")
    keys = [*SETTING, "controller", "seed"]
    dupes = df[df.duplicated(keys, keep=False)]
    if not dupes.empty:
        names = sorted(set(dupes["row"])) if "row" in dupes else []
        raise ReportError(f"{len(dupes)} rows repeat a setting, controller and seed: {', '.join(names[:6])}")
    return df


def commits(df) -> dict[str, int]:
    """Rows per commit ('not recorded' for rows without one)."""
    col = df["commit"] if "commit" in df else [None] * len(df)
    counts: dict[str, int] = {}
    for c in col:
        key = "not recorded" if c is None or (isinstance(c, float) and math.isnan(c)) else str(c)
        counts[key] = counts.get(key, 0) + 1
    return counts


def check_commits(df, allow_mixed: bool = False) -> dict[str, int]:
    """ReportError naming the commits (rows each) when the rows come from more than one."""
    counts = commits(df)
    if len(counts) > 1 and not allow_mixed:
        raise ReportError("the rows come from different commits: "
                          + ", ".join(f"{k} ({n} rows)" for k, n in counts.items())
                          + "; compare rows of one commit, or pass --allow-mixed-commits")
    return counts


def _values(group, key: str) -> dict[int, float]:
    if key not in group:
        return {}
    out = {}
    for seed, v in zip(group["seed"], group[key], strict=True):
        try:
            f = float(v)
        except (TypeError, ValueError):
            continue
        if not math.isnan(f):
            out[int(seed)] = f
    return out


def _controllers(df) -> list[str]:
    names = list(dict.fromkeys(df["controller"]))
    return sorted(names, key=lambda n: (n == BASELINE, n))     # the signal last


def settings(df) -> list[tuple]:
    order = {d: i for i, d in enumerate(DENSITIES)}
    keys = {tuple(r) for r in df[list(SETTING)].itertuples(index=False)}
    return sorted(keys, key=lambda k: (k[0], order.get(k[1], 99), k[2], k[3], k[4]))


def summary(df, metrics: Sequence[Metric] = (*MAIN, *SAFETY, *PLANNER)):
    """Long table: one line per setting, controller and metric with n, mean, the interval and the
    difference to fixed-time of the same setting (paired by seed) with its interval."""
    import pandas as pd

    lines = []
    present = [m for m in metrics if m.key in df]
    for setting in settings(df):
        sdf = df[(df[list(SETTING)] == pd.Series(setting, index=list(SETTING))).all(axis=1)]
        base = sdf[sdf["controller"] == BASELINE]
        for controller in _controllers(sdf):
            cdf = sdf[sdf["controller"] == controller]
            for m in present:
                vals = _values(cdf, m.key)
                if not vals:
                    continue
                e = mean_ci(list(vals.values()))
                line = {**dict(zip(SETTING, setting, strict=True)), "controller": controller, "metric": m.key,
                        "n": e.n, "mean": e.mean, "ci_half_width": e.half_width, "ci_low": e.low,
                        "ci_high": e.high, "diff": None, "diff_half_width": None, "diff_low": None,
                        "diff_high": None, "diff_n": None, "diff_paired": None, "diff_pct": None}
                base_vals = _values(base, m.key)
                if controller != BASELINE and base_vals:
                    d = paired_difference(vals, base_vals)
                    base_mean = mean_ci(list(base_vals.values())).mean
                    line.update(diff=d.mean, diff_half_width=d.half_width, diff_low=d.low, diff_high=d.high,
                                diff_n=d.n, diff_paired=d.paired,
                                diff_pct=100 * d.mean / base_mean if base_mean else None)
                lines.append(line)
    return pd.DataFrame(lines)


def saturation(df) -> dict[tuple, float | None]:
    """Each (layout, density, demand reading, duration, controller)'s saturation point: the
    largest demand scale at which, on average over seeds, fewer than 2 % of the vehicles due are
    still waiting to enter at the end (None: saturated at every scale run)."""
    out: dict[tuple, float | None] = {}
    if "waiting_share" not in df:
        return out
    keys = ["layout", "density", "demand_reading", "duration_s", "controller"]
    for key, g in df.groupby(keys, sort=False):
        ok = [scale for scale, sg in g.groupby("demand_scale")
              if sg["waiting_share"].mean() < SATURATION_SHARE]
        out[tuple(key)] = max(ok) if ok else None
    return out


def _setting_text(setting: tuple) -> list[str]:
    layout, density, scale, reading, duration = setting
    demand = f"x{demand_scale_text(scale)}" + (" per movement" if reading == "lanes-per-movement" else "")
    return [str(layout), density, demand, f"{duration:g}"]


def _estimate(line) -> Estimate:
    hw = line["ci_half_width"]
    return Estimate(line["mean"], None if hw is None or _nan(hw) else hw, int(line["n"]))


def _nan(x) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def _diff_text(line, fmt: str) -> str:
    if _nan(line["diff"]):
        return "-"
    hw = line["diff_half_width"]
    text = (fmt.format(line["diff"]) if _nan(hw) else f"{fmt.format(line['diff'])} ± {fmt.format(hw)}")
    text = ("+" if line["diff"] > 0 else "") + text
    pct = line["diff_pct"]
    extra = f"{pct:+.0f} %, " if not _nan(pct) else ""
    how = "pairs" if line["diff_paired"] else "unpaired"
    return f"{text} ({extra}{int(line['diff_n'])} {how}{', no CI' if _nan(hw) else ''})"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(r) + " |" for r in rows)]


def metric_table(long, m: Metric) -> list[str]:
    rows = []
    for _, line in long[long["metric"] == m.key].iterrows():
        setting = tuple(line[k] for k in SETTING)
        rows.append([*_setting_text(setting), line["controller"], str(int(line["n"])),
                     _estimate(line).text(m.fmt), _diff_text(line, m.fmt)])
    return _table(["layout", "density", "demand", "duration s", "controller", "seeds", "mean ± 95 % CI",
                   f"minus {BASELINE} ± 95 % CI"], rows)


def wide_table(long, metrics: Sequence[Metric], controllers: Sequence[str] | None = None) -> list[str]:
    """Setting and controller rows, one column per metric (mean ± CI)."""
    present = [m for m in metrics if m.key in set(long["metric"])]
    if not present:
        return []
    sub = long[long["metric"].isin([m.key for m in present])]
    if controllers is not None:
        sub = sub[sub["controller"].isin(controllers)]
    rows = []
    for key, g in sub.groupby([*SETTING, "controller"], sort=False):
        setting, controller = key[:-1], key[-1]
        by = {line["metric"]: line for _, line in g.iterrows()}
        cells = [_estimate(by[m.key]).text(m.fmt) if m.key in by else "-" for m in present]
        n = max(int(line["n"]) for line in by.values())
        rows.append([*_setting_text(tuple(setting)), controller, str(n), *cells])
    return _table(["layout", "density", "demand", "duration s", "controller", "seeds",
                   *(m.label for m in present)], rows) if rows else []


def grids(long) -> list[str]:
    """Per controller and demand: layout x density cells against the signal, as the README's:
    throughput as a share of the signal's, then the controller minus the signal in time loss /
    depart delay / total delay (s), bold where better on all four; a count under each grid."""
    out: list[str] = []
    diffs = long[long["metric"].isin(FOUR) & long["diff"].notna()]
    if diffs.empty:
        return out
    for (controller, scale, reading, duration), g in diffs.groupby(
            ["controller", "demand_scale", "demand_reading", "duration_s"], sort=False):
        cells: dict[tuple[int, str], str] = {}
        better = 0
        for (layout, density), cg in g.groupby(["layout", "density"], sort=False):
            by = {line["metric"]: line for _, line in cg.iterrows()}
            if not all(k in by for k in FOUR):
                continue
            share = 100 + by["throughput_veh_per_h"]["diff_pct"]
            dtl, ddd, dtot = (by[k]["diff"] for k in FOUR[1:])
            text = f"{share:.0f} %, {dtl:+.1f} / {ddd:+.1f} / {dtot:+.1f}"
            if share > 100 and dtl < 0 and ddd < 0 and dtot < 0:
                text, better = f"**{text}**", better + 1
            cells[(layout, density)] = text
        if not cells:
            continue
        layouts = sorted({k[0] for k in cells})
        dens = [d for d in DENSITIES if any(k[1] == d for k in cells)]
        demand = f"x{demand_scale_text(scale)}" + (" per movement" if reading == "lanes-per-movement" else "")
        out += ["", f"{controller} against {BASELINE}, demand {demand}, {duration:g} s (throughput share, "
                    "time loss / depart delay / total delay difference s; bold: better on all four):", ""]
        out += _table(["layout", *dens], [[str(lay), *(cells.get((lay, d), "-") for d in dens)]
                                          for lay in layouts])
        out += ["", f"better than the signal on all four in {better} of {len(cells)} settings"]
    return out


def route_warnings(df) -> list[str]:
    """Settings and seeds whose controllers were due different numbers of vehicles (their routes
    differ, so their rows do not compare)."""
    if "vehicles_due" not in df:
        return []
    out = []
    for key, g in df.groupby([*SETTING, "seed"], sort=False):
        due = {c: v for c, v in zip(g["controller"], g["vehicles_due"], strict=True) if not _nan(v)}
        if len(set(due.values())) > 1:
            out.append(f"{' '.join(_setting_text(tuple(key[:5])))} seed {key[5]}: vehicles due "
                       + ", ".join(f"{c} {int(v)}" for c, v in due.items()))
    return out


def markdown(df, long, commit_counts: dict[str, int], *, sources: Sequence[str] = ()) -> str:
    lines = ["# Campaign summary", ""]
    if sources:
        lines.append("Results: " + ", ".join(sources))
    seeds = sorted({int(s) for s in df["seed"]})
    lines += [f"{len(df)} rows, {len(settings(df))} settings, controllers {', '.join(_controllers(df))}, "
              f"seeds {seeds[0]}..{seeds[-1]} ({len(seeds)})" if seeds else "",
              "Commits: " + ", ".join(f"{k} ({n} rows)" for k, n in commit_counts.items())]
    if "dirty" in df and df["dirty"].fillna(False).astype(bool).any():
        lines.append(f"{int(df['dirty'].fillna(False).astype(bool).sum())} rows ran from a tree with "
                     "uncommitted changes (+dirty)")
    lines += ["", "Mean over seeds ± the half-width of its 95 % confidence interval (t distribution); "
              f"the difference to {BASELINE} of the same setting is paired by seed (n pairs), Welch's "
              "where no seed is shared; one seed gives no interval.", ""]
    for m in MAIN:
        if m.key in set(long["metric"]):
            lines += [f"## {m.label}", "", *metric_table(long, m), ""]
    safety = wide_table(long, SAFETY)
    if safety:
        lines += ["## Safety counts (per run)", "", *safety, ""]
    planner_controllers = (sorted(set(df.loc[df["base_controller"] == "dsip", "controller"]))
                           if "base_controller" in df else None)
    planner = wide_table(long, PLANNER, planner_controllers)
    if planner:
        lines += ["## Planner", "", *planner, ""]
    grid = grids(long)
    if grid:
        lines += [f"## Against {BASELINE}", *grid, ""]
    sat = saturation(df)
    if sat and len(set(df["demand_scale"])) > 1:
        largest = df.groupby(["layout", "density", "demand_reading", "duration_s", "controller"])[
            "demand_scale"].max()
        rows = [[str(k[0]), k[1], k[4], "saturated at every scale run" if v is None else (
            f"x{demand_scale_text(v)}" + (" (not saturated up to the largest scale run)"
                                         if v >= largest[k] else ""))] for k, v in sat.items()]
        lines += ["## Saturation points", "",
                  "The largest demand scale at which fewer than 2 % of the vehicles due are still waiting "
                  "to enter at the end (mean over seeds).", "",
                  *_table(["layout", "density", "controller", "saturation point"], rows), ""]
    warn = route_warnings(df)
    if warn:
        lines += ["## Warnings", "", "Controllers of the same setting and seed were due different "
                  "numbers of vehicles (their routes differ):", "", *(f"- {w}" for w in warn), ""]
    return "\n".join(lines).rstrip() + "\n"


def write_report(df, out: Path, *, allow_mixed_commits: bool = False, sources: Sequence[str] = (),
                 figures: bool = True, timeseries=None) -> tuple[str, list[Path]]:
    """summary.md, summary.csv and the figures under ``out``; returns the markdown and the files."""
    counts = check_commits(df, allow_mixed_commits)
    long = summary(df)
    text = markdown(df, long, counts, sources=sources)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.md").write_text(text)
    long.to_csv(out / "summary.csv", index=False)
    files = [out / "summary.md", out / "summary.csv"]
    if figures:
        from dsip_ros.campaign import figures as fig

        files += fig.write_figures(df, long, out / "figures", timeseries=timeseries,
                                   saturation_points=saturation(df))
    return text, files
