"""``dsip snapshot``: the scene of a bag at a time, and the errors that name what is wrong."""

from __future__ import annotations

import pytest

from dsip_ros.cli import main
from dsip_ros.live import scene as sc
from dsip_ros.live import snapshot
from tests.live.util import STEP_S, write_scene_bag

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return write_scene_bag(tmp_path_factory.mktemp("snap") / "bag", steps=30)


def test_the_scene_is_the_last_states_and_plan_at_or_before_the_time(bag):
    scene = snapshot.scene_at(bag, 1.05)
    assert scene.frame.step == 10                      # states at 1.0 s, not 1.1 s
    assert scene.frame.plan_id == 2                    # made at step 8; the next, at step 12, is later
    assert {v.vehicle_id: v.driver for v in scene.frame.vehicles} == {"w1": sc.DRIVER_PLANNER,
                                                                      "s1": sc.DRIVER_STOPPED}
    assert (scene.first_time_s, scene.last_time_s) == pytest.approx((STEP_S, 30 * STEP_S))
    assert len(scene.static.zones) == 2 and scene.has_plans
    before_any_plan = snapshot.scene_at(bag, 0.3)
    assert before_any_plan.frame.plan_id is None and before_any_plan.frame.trajectories == ()


def test_the_end_of_the_bag_is_within_it_but_not_a_step_past_it(bag):
    assert snapshot.scene_at(bag, 3.0).frame.step == 30
    after = r"after the bag's last vehicle states.*0\.1 s to 3\.0 s"
    with pytest.raises(snapshot.TimeOutsideBagError, match=after):
        snapshot.scene_at(bag, 3.5)


@pytest.mark.parametrize("time_s", [0.05, -1.0])
def test_a_time_before_the_first_states_is_named(bag, time_s):
    before = r"before the bag's first vehicle states, at 0\.1 s"
    with pytest.raises(snapshot.TimeOutsideBagError, match=before):
        snapshot.scene_at(bag, time_s)


def test_a_time_that_is_not_a_number_is_refused(bag):
    with pytest.raises(snapshot.TimeOutsideBagError, match="finite"):
        snapshot.scene_at(bag, float("nan"))


@pytest.mark.parametrize(("missing", "named"), [({"with_map": False}, "/dsip/map"),
                                                ({"with_states": False}, "/dsip/vehicle_states")])
def test_a_bag_without_the_map_or_the_states_is_named(tmp_path, missing, named):
    path = write_scene_bag(tmp_path / "bag", steps=5, **missing)
    with pytest.raises(snapshot.MissingTopicError, match=f"has no {named}"):
        snapshot.scene_at(path, 0.2)


def test_a_bag_without_plans_draws_the_vehicles_without_lines(tmp_path):
    path = write_scene_bag(tmp_path / "bag", steps=5, with_plans=False)
    scene = snapshot.scene_at(path, 0.2)
    assert not scene.has_plans and scene.frame.trajectories == ()
    assert scene.frame.counts[sc.DRIVER_SUMO] == 1


def test_the_verb_writes_a_png(bag, tmp_path, capsys):
    out = tmp_path / "fig" / "t1.png"
    assert main(["snapshot", str(bag), "--time", "1.0", "--out", str(out), "--radius", "70"]) == 0
    data = out.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 10_000
    printed = capsys.readouterr().out
    assert "2 vehicles (1 planner, 1 stopped), plan 2" in printed and str(out) in printed


def test_the_verb_names_a_bad_time_and_a_missing_topic(bag, tmp_path, capsys):
    assert main(["snapshot", str(bag), "--time", "99", "--out", str(tmp_path / "x.png")]) == 2
    assert "--time 99 s is after the bag's last vehicle states" in capsys.readouterr().err
    no_map = write_scene_bag(tmp_path / "nomap", steps=3, with_map=False)
    assert main(["snapshot", str(no_map), "--time", "0.2", "--out", str(tmp_path / "y.png")]) == 2
    assert "has no /dsip/map" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists() and not (tmp_path / "y.png").exists()
    assert main(["snapshot", str(tmp_path / "nothing"), "--time", "1"]) == 2
    assert "nothing" in capsys.readouterr().err


def test_the_strip_of_a_straight_line_is_a_rectangle():
    poly = snapshot.strip_polygon([(0.0, 0.0), (10.0, 0.0)], 2.0)
    assert poly.tolist() == [[0.0, 1.0], [10.0, 1.0], [10.0, -1.0], [0.0, -1.0]]
