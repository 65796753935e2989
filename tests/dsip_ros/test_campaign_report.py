"""``dsip report``: means and 95 % t-intervals over seeds, paired differences to fixed-time, the
saturation point, the refusal of mixed commits, and the figure files."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest

from dsip_ros import cli
from dsip_ros.campaign import report
from dsip_ros.campaign.stats import mean_ci, paired_difference, t_quantile

# two-sided 95 %: t_{0.975, df} as printed in the tables
T975 = {1: 12.7062, 2: 4.3027, 3: 3.1824, 4: 2.7764, 9: 2.2622, 29: 2.0452, 120: 1.9799}


@pytest.mark.parametrize(("df", "t"), sorted(T975.items()))
def test_t_quantiles_match_the_table(df: int, t: float) -> None:
    assert t_quantile(0.975, df) == pytest.approx(t, abs=5e-5)
    assert t_quantile(0.025, df) == pytest.approx(-t, abs=5e-5)


def test_mean_ci_and_the_paired_difference() -> None:
    e = mean_ci([7.0, 8.0, 12.0])                 # mean 9, s = sqrt(7)
    assert e.mean == 9.0 and e.n == 3
    assert e.half_width == pytest.approx(T975[2] * math.sqrt(7 / 3), rel=1e-4)
    one = mean_ci([5.0])
    assert one.half_width is None and one.text() == "5.00 (n=1, no CI)"
    d = paired_difference({0: 7.0, 1: 8.0, 2: 12.0}, {0: 10.0, 1: 12.0, 2: 14.0})   # -3, -4, -2
    assert (d.mean, d.n, d.paired) == (-3.0, 3, True)
    assert d.half_width == pytest.approx(T975[2] * 1 / math.sqrt(3), rel=1e-4)
    w = paired_difference({0: 1.0, 1: 3.0}, {5: 2.0, 6: 6.0})        # no seed in common: Welch
    assert not w.paired and w.mean == -2.0 and w.half_width > 0


def _row(controller, seed, time_loss, throughput, *, layout=4, density="MinD", scale=1.0, commit="abc1234",
         waiting=0, depart=5.0, total=20.0):
    return {"layout": layout, "density": density, "demand_scale": scale,
            "demand_reading": "lanes-per-direction", "controller": controller, "seed": seed,
            "duration_s": 1000.0, "row": f"L{layout}-{density}-s{seed}-{controller}-x{scale}",
            "base_controller": "dsip" if controller.startswith("dsip") else controller,
            "commit": commit, "dirty": False, "mean_time_loss_s": time_loss,
            "throughput_veh_per_h": throughput,
            "mean_depart_delay_s": depart, "mean_total_delay_s": total, "gap_violations": 0,
            "abrupt_decelerations": seed, "sumo_collisions": 0, "vehicles_departed": 100 - waiting,
            "vehicles_waiting_to_enter": waiting, "vehicles_due": 100, "waiting_share": waiting / 100}


def _frame() -> pd.DataFrame:
    rows = []
    for seed, (dsip, ft) in enumerate([(7.0, 10.0), (8.0, 12.0), (12.0, 14.0)]):
        rows += [_row("dsip", seed, dsip, 1200.0 + seed, depart=2.0, total=10.0),
                 _row("fixed-time", seed, ft, 1000.0)]
    rows.append(_row("dsip", 0, 30.0, 900.0, density="MaxD"))          # one seed: no interval
    rows.append(_row("fixed-time", 0, 20.0, 1000.0, density="MaxD"))
    return pd.DataFrame(rows)


def test_summary_has_means_intervals_and_differences_per_setting() -> None:
    long = report.summary(_frame())
    tl = long[(long["metric"] == "mean_time_loss_s") & (long["density"] == "MinD")].set_index("controller")
    assert tl.loc["dsip", "mean"] == 9.0 and tl.loc["dsip", "n"] == 3
    assert tl.loc["dsip", "ci_half_width"] == pytest.approx(T975[2] * math.sqrt(7 / 3), rel=1e-4)
    assert tl.loc["dsip", "diff"] == -3.0 and bool(tl.loc["dsip", "diff_paired"])
    assert tl.loc["dsip", "diff_half_width"] == pytest.approx(T975[2] / math.sqrt(3), rel=1e-4)
    assert tl.loc["dsip", "diff_pct"] == pytest.approx(-25.0)
    assert pd.isna(tl.loc["fixed-time", "diff"])
    one = long[(long["metric"] == "mean_time_loss_s") & (long["density"] == "MaxD")].set_index("controller")
    assert one.loc["dsip", "n"] == 1 and pd.isna(one.loc["dsip", "ci_half_width"])
    assert one.loc["dsip", "diff"] == 10.0 and pd.isna(one.loc["dsip", "diff_half_width"])
    text = report.markdown(_frame(), long, {"abc1234": 8})
    assert "| 4 | MinD | x1 | 1000 | dsip | 3 | 9.00 ± 6.57 | -3.00 ± 2.48 (-25 %, 3 pairs) |" in text
    assert "| 4 | MaxD | x1 | 1000 | dsip | 1 | 30.00 (n=1, no CI) | +10.00 (+50 %, 1 pairs, no CI) |" in text
    # the README's cells: throughput share, then time loss / depart delay / total delay differences
    assert "**120 %, -3.0 / -3.0 / -10.0**" in text and "better than the signal on all four in 1 of 2" in text


def test_saturation_is_the_largest_scale_with_under_two_percent_waiting() -> None:
    rows = []
    for scale, waiting_dsip, waiting_ft in ((0.25, 0, 0), (0.5, 1, 3), (0.75, 2, 9), (1.0, 5, 20)):
        for seed in (0, 1):
            rows += [_row("dsip", seed, 5.0, 1000.0, scale=scale, waiting=waiting_dsip),
                     _row("fixed-time", seed, 6.0, 900.0, scale=scale, waiting=waiting_ft)]
    sat = report.saturation(pd.DataFrame(rows))
    key = (4, "MinD", "lanes-per-direction", 1000.0)
    assert sat[(*key, "dsip")] == 0.5 and sat[(*key, "fixed-time")] == 0.25


def test_mixed_commits_are_refused_by_name_unless_allowed(tmp_path: Path, capsys) -> None:
    df = _frame()
    df.loc[df["seed"] == 2, "commit"] = "def5678"
    with pytest.raises(report.ReportError, match=r"abc1234 \(6 rows\), def5678 \(2 rows\)"):
        report.check_commits(df)
    assert report.check_commits(df, allow_mixed=True) == {"abc1234": 6, "def5678": 2}
    path = tmp_path / "results.parquet"
    df.to_parquet(path, index=False)
    assert cli.main(["report", str(path), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert "different commits: abc1234 (6 rows), def5678 (2 rows)" in err and "--allow-mixed-commits" in err
    assert cli.main(["report", str(path), "--no-figures", "--allow-mixed-commits"]) == 0
    assert "Commits: abc1234 (6 rows), def5678 (2 rows)" in capsys.readouterr().out


def test_duplicate_rows_are_refused() -> None:
    df = _frame()
    with pytest.raises(report.ReportError, match="repeat a setting, controller and seed"):
        report.combine([df, df])


def test_report_writes_tables_and_figures(tmp_path: Path, capsys) -> None:
    rows = [r for scale in (0.5, 1.0) for r in _frame().assign(demand_scale=scale).to_dict("records")]
    for r in rows:
        r["row"] += f"-{r['demand_scale']}"
    pd.DataFrame(rows).to_csv(tmp_path / "results.csv", index=False)
    pd.DataFrame([{"layout": 4, "density": "MinD", "demand_scale": 1.0,
                   "demand_reading": "lanes-per-direction",
                   "controller": c, "seed": s, "duration_s": 1000.0, "time_s": t, "mean_time_loss_s": t / 10,
                   "mean_speed_mps": 10 - t / 100} for c in ("dsip", "fixed-time") for s in (0, 1)
                  for t in (10.0, 20.0, 30.0)]).to_parquet(tmp_path / "timeseries.parquet", index=False)
    out = tmp_path / "rep"
    assert cli.main(["report", str(tmp_path / "results.csv"), "--out", str(out)]) == 0
    assert "## mean time loss s" in capsys.readouterr().out
    assert (out / "summary.md").read_text().startswith("# Campaign summary")
    assert {"controller", "metric", "mean", "ci_low", "ci_high", "diff", "diff_n"} <= set(
        pd.read_csv(out / "summary.csv").columns)
    names = {p.name for p in (out / "figures").iterdir()}
    for stem in ("bars-mean_time_loss_s-x1-1000s", "bars-throughput_veh_per_h-x0.5-1000s",
                 "demand-MinD-1000s", "demand-MaxD-1000s", "safety-x1-1000s", "timeseries-L4-x1-1000s"):
        assert {f"{stem}.png", f"{stem}.svg"} <= names, stem
    assert all((out / "figures" / n).stat().st_size > 1000 for n in names)
