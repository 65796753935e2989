"""``--live`` on ``dsip run``: the live view's child, its port and the subscriber the bridge waits for."""

from __future__ import annotations

import argparse

import pytest

from dsip_ros.cli import CliError
from dsip_ros.commands import run as run_cmd


@pytest.fixture
def parser():
    p = argparse.ArgumentParser()
    run_cmd.add_run_arguments(p)
    return p


def test_live_adds_the_live_child_and_one_states_subscriber(parser, tmp_path):
    base = ["--controller", "fixed-time", "--out", str(tmp_path)]
    plain = run_cmd.config_from_args(parser.parse_args(base))
    live = run_cmd.config_from_args(parser.parse_args([*base, "--live", "--live-port", "9001"]))
    assert plain.live_port is None and live.live_port == 9001
    assert live.expected_subscribers == plain.expected_subscribers + 1
    assert live.bridge_config().expected_subscribers == live.expected_subscribers
    *_, none = run_cmd._child_specs(plain, "python")
    *_, spec = run_cmd._child_specs(live, "python")
    assert none is None
    assert spec.name == "live" and spec.argv == ("python", "-m", run_cmd.LIVE_MODULE, "--port", "9001")
    assert spec.ready_marker == run_cmd.LIVE_READY_MARKER


def test_the_ready_marker_is_the_one_the_node_prints():
    from dsip_ros.live import node

    assert node.READY_MARKER == run_cmd.LIVE_READY_MARKER


def test_the_port_defaults_and_a_bad_one_is_refused(parser, tmp_path):
    base = ["--controller", "fixed-time", "--out", str(tmp_path), "--live"]
    assert run_cmd.config_from_args(parser.parse_args(base)).live_port == run_cmd.DEFAULT_LIVE_PORT
    assert run_cmd.config_from_args(parser.parse_args([*base, "--live-port", "0"])).live_port == 0
    with pytest.raises(CliError, match=r"--live-port must be 0\.\.65535, got 70000"):
        run_cmd.config_from_args(parser.parse_args([*base, "--live-port", "70000"]))
    # without --live the port is not used, so not checked
    assert run_cmd.config_from_args(parser.parse_args(
        ["--controller", "fixed-time", "--out", str(tmp_path), "--live-port", "70000"])).live_port is None


def test_the_run_config_checks_the_port_itself(tmp_path):
    from dsip_ros.config import RunConfig, ScenarioChoice

    scenario = ScenarioChoice(layout=4, density="MedD", controller="fixed-time", seed=0, duration_s=10.0)
    with pytest.raises(ValueError, match="live_port"):
        RunConfig(scenario=scenario, out_dir=tmp_path, live_port=-1)
