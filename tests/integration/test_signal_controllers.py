"""Every signal controller runs a short offline scenario and vehicles flow through its lights."""

from __future__ import annotations

import pytest

from sim_bridge.offline import run_offline_detailed
from sim_bridge.scenario import SIGNAL_CONTROLLERS, ScenarioSpec, generate_scenario
from sim_bridge.signals.learned.checkpoint import default_checkpoint_path

pytestmark = pytest.mark.integration

LEARNED = ("mplight", "colight")
# the learned controllers run with their shipped checkpoint
SHIPPED = [c for c in SIGNAL_CONTROLLERS if c not in LEARNED or default_checkpoint_path(c, 4).is_file()]


@pytest.mark.parametrize("controller", SHIPPED)
def test_each_signal_controller_lets_vehicles_through(controller, tmp_path):
    spec = ScenarioSpec.from_layout(4, density="MedD", controller=controller, seed=0, duration_s=150.0)
    run = run_offline_detailed(generate_scenario(spec, tmp_path / "cache"))
    m = run.metrics.to_json_dict()
    # 150 s of MedD: about 450 vehicles due, the first arrive after about 30 s
    assert m["vehicles_departed"] > 150
    assert m["vehicles_arrived"] > 60, m
    assert m["sumo_collisions"] == 0
    assert 0.0 <= m["mean_time_loss_s"] < 150.0


def test_the_learned_controllers_ship_for_the_4_lane_layout():
    assert default_checkpoint_path("mplight", 4).is_file()
