"""A tiny campaign end to end: a real local Ray instance, two real fixed-time ``dsip run`` rows
(1 layout, 2 seeds, 20 s), the tidy results, a rerun that skips both, and ``dsip report``."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from dsip_ros import cli

pytestmark = pytest.mark.integration


def test_a_tiny_campaign_through_ray(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    campaign = tmp_path / "tiny.toml"
    campaign.write_text(f'layouts = [4]\ndensities = ["MinD"]\ncontrollers = ["fixed-time"]\n'
                        f'seeds = [0, 1]\nduration_s = 20\nout = "{out}"\n')
    assert cli.main(["experiments", str(campaign), "--workers", "2", "--no-progress"]) == 0
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 2 and sorted(df["seed"]) == [0, 1]
    assert set(df["controller"]) == {"fixed-time"} and (df["duration_s"] == 20).all()
    assert df["commit"].notna().all() and (df["vehicles_departed"] > 0).all()
    for name in df["row"]:
        assert (out / name / "run.log").read_text().startswith("$ ")
    assert len(pd.read_parquet(out / "timeseries.parquet")) >= 2
    capsys.readouterr()
    assert cli.main(["experiments", str(campaign), "--workers", "2", "--no-progress"]) == 0
    assert "2 skipped" in capsys.readouterr().err
    assert cli.main(["report", str(out), "--allow-mixed-commits"]) == 0
    assert (out / "report" / "figures" / "bars-mean_time_loss_s-x1-20s.png").exists()
