"""Campaign files: the shipped ones parse to their grids, each kind of bad key is refused by name
before anything starts, and flags override the file's keys."""

from __future__ import annotations

from pathlib import Path

import pytest

from dsip_ros import cli
from dsip_ros.campaign.spec import CampaignError, load_campaign, parse_campaign

REPO = Path(__file__).resolve().parents[2]


def test_the_shipped_campaigns_are_the_grids_they_say() -> None:
    paper = load_campaign(REPO / "campaigns" / "paper.toml")
    assert paper.seeds == tuple(range(30)) and paper.duration_s == 1000
    assert paper.controllers == ("dsip", "dsip-batch", "fixed-time")
    assert len(paper.rows()) == 3 * 5 * 3 * 30
    quick = load_campaign(REPO / "campaigns" / "quick.toml")
    assert [r.name for r in quick.rows()][:2] == ["L4-MinD-s0-dsip-300s-x0.25",
                                                  "L4-MinD-s0-fixed-time-300s-x0.25"]
    assert len(quick.rows()) == 12
    curve = load_campaign(REPO / "campaigns" / "demand-curve.toml")
    assert curve.demand_scales == (0.1, 0.25, 0.5, 0.75, 1.0) and len(curve.rows()) == 3 * 5 * 3 * 3


def test_a_variant_table_gives_typed_planner_params() -> None:
    c = parse_campaign({"controllers": ["slow", "fixed-time"], "seeds": {"range": [2, 4]},
                        "variants": {"slow": {"controller": "dsip",
                                              "planner_params": {"denoise_steps": 20, "use_cbs": False,
                                                                 "window_policy": "fcfs"}}}})
    (slow, fixed) = c.selected_variants()
    assert slow.planner_params == ("denoise_steps:=20", "use_cbs:=false", 'window_policy:="fcfs"')
    assert fixed.planner_params == () and c.seeds == (2, 3)
    listed = parse_campaign({"controllers": ["nocbs"],
                             "variants": {"nocbs": {"controller": "dsip",
                                                    "planner_params": ["use_cbs:=false"]}}})
    assert listed.variant("nocbs").planner_params == ("use_cbs:=false",)


@pytest.mark.parametrize(("data", "message"), [
    ({"layout": [4]}, r"unknown key layout \(did you mean layouts"),
    ({"layouts": [5]}, r"layouts: unknown layout 5; the layouts are 4, 6, 8"),
    ({"densities": ["MedD", "MidD"]}, r"densities: unknown density MidD \(did you mean MinD, MedD\?\)"),
    ({"controllers": ["dsip-batc"]}, r"controllers: unknown controller dsip-batc \(did you mean dsip-batch"),
    ({"demand_reading": "lanes"}, r"demand_reading: unknown demand reading lanes"),
    ({"demand_scales": [3.0]}, r"demand_scales must be a finite number within 0.05..2"),
    ({"seeds": {"ragne": [0, 3]}}, r"seeds: unknown key ragne \(did you mean range\?\)"),
    ({"seeds": {"range": [3, 3]}}, r"seeds.range must be \[FIRST, END\]"),
    ({"duration_s": 0}, r"duration_s must be a number"),
    ({"layouts": 4}, r"layouts must be a non-empty list"),
    ({"controllers": ["x"], "variants": {"x": {"controller": "dsip", "planner_param": {}}}},
     r"variants.x: unknown key planner_param \(did you mean planner_params\?\)"),
    ({"controllers": ["x"], "variants": {"x": {"controller": "dsp"}}},
     r"variants.x.controller: unknown controller dsp \(did you mean dsip"),
    ({"controllers": ["x"], "variants": {"x": {"controller": "dsip", "planner_params": {"use_cb": False}}}},
     r"variants.x.planner_params: unknown planner parameter use_cb \(did you mean use_cbs"),
    ({"controllers": ["x"],
      "variants": {"x": {"controller": "dsip", "planner_params": {"torch_threads": "2"}}}},
     r"variants.x.planner_params: planner parameter torch_threads takes an integer"),
    ({"controllers": ["x"],
      "variants": {"x": {"controller": "fixed-time", "planner_params": {"use_cbs": False}}}},
     r"variants.x.planner_params: planner parameters need a planner-driven controller"),
    ({"controllers": ["dsip"], "variants": {"x": {"controller": "dsip"}}},
     r"variants.x is defined but controllers does not name it"),
    ({"controllers": ["dsip"], "variants": {"dsip": {"controller": "dsip"}}},
     r"variants.dsip: dsip is a built-in"),
])
def test_each_kind_of_bad_key_is_refused_by_name(data, message) -> None:
    with pytest.raises(CampaignError, match=message):
        parse_campaign(data, "c.toml")


def test_a_bad_campaign_file_stops_before_any_row(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('layouts = [4]\ndensities = ["MinD"]\ncontrolers = ["dsip"]\n')
    out = tmp_path / "out"
    assert cli.main(["experiments", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"dsip: {bad}: unknown key controlers (did you mean controllers?)" in err
    assert not out.exists()
    (tmp_path / "broken.toml").write_text("layouts = [4\n")
    assert cli.main(["experiments", str(tmp_path / "broken.toml"), "--dry-run"]) == 2
    assert "not valid TOML" in capsys.readouterr().err


def test_flags_override_the_campaign_file(tmp_path: Path, capsys) -> None:
    f = tmp_path / "c.toml"
    f.write_text('layouts = [6]\ndensities = ["HigD"]\ncontrollers = ["dsip", "slow"]\nseeds = [0, 1]\n'
                 'duration_s = 60\n[variants.slow]\ncontroller = "dsip"\n'
                 'planner_params = { denoise_steps = 20 }\n')
    assert cli.main(["experiments", str(f), "--dry-run"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines == ["layout 6 HigD seed 0 dsip ", "layout 6 HigD seed 0 slow denoise_steps:=20",
                     "layout 6 HigD seed 1 dsip ", "layout 6 HigD seed 1 slow denoise_steps:=20"]
    assert cli.main(["experiments", str(f), "--seeds", "7", "--controllers", "slow", "fixed-time",
                     "--densities", "MinD", "--dry-run"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        "layout 6 MinD seed 7 slow denoise_steps:=20", "layout 6 MinD seed 7 fixed-time "]
    assert cli.main(["experiments", str(f), "--controllers", "nope", "--dry-run"]) == 2
    assert "with flags: controllers: unknown controller nope" in capsys.readouterr().err


def test_help_says_flags_override_the_file(capsys) -> None:
    with pytest.raises(SystemExit):
        cli.main(["experiments", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "a flag given overrides that key of the campaign file" in text
    assert "--workers N" in text and "--address ADDR" in text


def test_the_signal_baselines_are_campaign_controllers(monkeypatch, tmp_path) -> None:
    from sim_bridge.signals.learned import checkpoint

    c = parse_campaign({"controllers": ["fixed-time", "actuated", "max-pressure"], "layouts": [4, 8]})
    assert [v.controller for v in c.selected_variants()] == ["fixed-time", "actuated", "max-pressure"]
    assert c.rows()[1].name == "L4-MinD-s1-actuated-1000s"
    # a learned controller needs a checkpoint for every layout of the campaign, checked up front
    monkeypatch.setattr(checkpoint, "MODELS_DIR", tmp_path)
    with pytest.raises(CampaignError, match=r"controllers: mplight: no mplight checkpoint for layout 4 at "
                                            r".*mplight-layout4\.pt: rebuild it with `dsip train-baseline "
                                            r"mplight --layout 4`"):
        parse_campaign({"controllers": ["fixed-time", "mplight"], "layouts": [4]})
