"""Shared fixtures of the sim_bridge tests: one scenario cache per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_bridge.scenario import ScenarioFiles, ScenarioSpec, generate_scenario


@pytest.fixture(scope="session")
def scenario_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("scenario-cache")


@pytest.fixture(scope="session")
def make_scenario(scenario_cache: Path):
    def _make(**kwargs) -> ScenarioFiles:
        return generate_scenario(ScenarioSpec(**kwargs), cache_dir=scenario_cache)

    return _make
