"""Metrics on synthetic snapshots: footprint gaps, time loss, abrupt decelerations, episodes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dsip_ros.types import StateSnapshot, VehicleState
from sim_bridge.metrics import (
    MetricsCollector,
    RunMetadata,
    candidate_pairs,
    footprint_corners,
    pairwise_gaps,
    rectangle_gaps,
)

META = RunMetadata(controller="test", layout=4, density="MedD", seed=0, duration_s=100.0)
DT = 0.1


def veh(vid, x, y, heading=0.0, speed=0.0, lane="L_0", length=5.0, width=1.8) -> VehicleState:
    return VehicleState(id=vid, x_m=x, y_m=y, heading_rad=heading, speed_mps=speed, accel_mps2=0.0,
                        lane_id=lane, route_edges=("L",), length_m=length, width_m=width)


def snap(step, *vehicles) -> StateSnapshot:
    return StateSnapshot(step=step, time_s=round(step * DT, 9), step_length_s=DT, vehicles=tuple(vehicles))


def gap_of(a: VehicleState, b: VehicleState) -> float:
    ca = footprint_corners(*(np.array([v]) for v in (a.x_m, a.y_m, a.heading_rad, a.length_m, a.width_m)))
    cb = footprint_corners(*(np.array([v]) for v in (b.x_m, b.y_m, b.heading_rad, b.length_m, b.width_m)))
    return float(rectangle_gaps(ca, cb)[0])


# --- geometry --------------------------------------------------------------------------------

def test_footprint_extends_backwards_from_the_front_bumper():
    one = [np.array([v]) for v in (0.0, 0.0, 0.0, 5.0, 2.0)]
    c = footprint_corners(*one)[0]
    assert c[:, 0].min() == pytest.approx(-5.0) and c[:, 0].max() == pytest.approx(0.0)
    assert c[:, 1].min() == pytest.approx(-1.0) and c[:, 1].max() == pytest.approx(1.0)
    north = footprint_corners(np.array([0.0]), np.array([0.0]), np.array([math.pi / 2]), np.array([5.0]),
                              np.array([2.0]))[0]
    assert north[:, 1].min() == pytest.approx(-5.0) and north[:, 1].max() == pytest.approx(0.0)


def test_queued_vehicles_at_min_gap_are_2_5_m_apart():
    assert gap_of(veh("a", 0.0, 0.0), veh("b", -7.5, 0.0)) == pytest.approx(2.5)


def test_side_by_side_in_adjacent_lanes():
    assert gap_of(veh("a", 0.0, 0.0), veh("b", 0.0, 3.5)) == pytest.approx(3.5 - 1.8)
    assert gap_of(veh("a", 0.0, 0.0), veh("b", 0.0, 3.2)) == pytest.approx(1.4)   # < 1.5 with 3.2 m lanes


def test_overlap_and_crossing_give_zero():
    assert gap_of(veh("a", 0.0, 0.0), veh("b", -2.0, 0.5)) == 0.0
    # perpendicular, crossing through the middle (no corner inside the other rectangle):
    # b faces north, so its body runs from y = 2 back to y = -2
    crossing = veh("b", -1.25, 2.0, heading=math.pi / 2, length=4.0, width=0.5)
    assert gap_of(veh("a", 2.5, 0.0), crossing) == 0.0
    facing_south = veh("b", -1.25, 2.0, heading=-math.pi / 2, length=4.0, width=0.5)   # body y in [2, 6]
    assert gap_of(veh("a", 2.5, 0.0), facing_south) == pytest.approx(2.0 - 0.9)


def test_corner_to_corner_distance():
    # b rotated 90 deg, its nearest corner diagonally off a's front-left corner by (1, 1)
    a = veh("a", 0.0, 0.0)                                   # corners x in [-5, 0], y in [-0.9, 0.9]
    b = veh("b", 1.9, 1.9 + 5.0, heading=math.pi / 2)        # x in [1, 2.8], y in [1.9, 6.9]
    assert gap_of(a, b) == pytest.approx(math.hypot(1.0, 1.0))


def test_rectangle_gaps_agree_with_sampled_perimeters():
    rng = np.random.default_rng(0)
    a_c, b_c = [], []
    for _ in range(200):
        a_c.append((rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-np.pi, np.pi)))
        b_c.append((rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-np.pi, np.pi)))
    a_c, b_c = np.array(a_c), np.array(b_c)
    ln, wd = np.full(200, 4.5), np.full(200, 1.8)
    ca = footprint_corners(a_c[:, 0], a_c[:, 1], a_c[:, 2], ln, wd)
    cb = footprint_corners(b_c[:, 0], b_c[:, 1], b_c[:, 2], ln, wd)
    gaps = rectangle_gaps(ca, cb)
    t = np.linspace(0, 1, 100, endpoint=False)

    def perimeter(c):
        return np.concatenate([c[k] + t[:, None] * (c[(k + 1) % 4] - c[k]) for k in range(4)])

    checked = 0
    for k in range(200):
        pa, pb = perimeter(ca[k]), perimeter(cb[k])
        sampled = np.sqrt(((pa[:, None] - pb[None]) ** 2).sum(-1)).min()
        if gaps[k] > 0:
            assert sampled + 1e-9 >= gaps[k] and sampled - gaps[k] < 0.05
            checked += 1
        else:
            # overlapping: perimeters cross or one contains the other -> sampled distance is tiny or a
            # corner of one lies inside the other
            assert sampled < 0.05 or _contains(ca[k], cb[k]) or _contains(cb[k], ca[k])
    assert checked > 50


def _contains(outer, inner) -> bool:
    p = inner[0]
    signs = [np.cross(outer[(k + 1) % 4] - outer[k], p - outer[k]) for k in range(4)]
    return all(s >= 0 for s in signs) or all(s <= 0 for s in signs)


def test_candidate_pairs_equal_brute_force():
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-60, 60, 400), rng.uniform(-60, 60, 400)
    i, j = candidate_pairs(x, y, 8.0)
    got = set(zip(i.tolist(), j.tolist(), strict=True))
    d = np.hypot(x[:, None] - x[None], y[:, None] - y[None])
    bi, bj = np.nonzero(np.triu(d <= 8.0, 1))
    assert got == set(zip(bi.tolist(), bj.tolist(), strict=True))
    assert len(got) == i.size                                   # each pair once


def test_pairwise_gaps_skips_far_pairs_and_handles_tiny_inputs():
    i, _, g = pairwise_gaps([0.0, 100.0], [0.0, 0.0], [0.0, 0.0], [5.0, 5.0], [1.8, 1.8])
    assert i.size == 0 and g.size == 0
    i, _, g = pairwise_gaps([0.0], [0.0], [0.0], [5.0], [1.8])
    assert g.size == 0


# --- collector -------------------------------------------------------------------------------

def collector(**kwargs) -> MetricsCollector:
    return MetricsCollector(META, 13.89, DT, **kwargs)


def test_time_loss_accumulates_sumo_formula_and_skips_insertion_step():
    mc = collector(lane_speed_limits_mps={"slow_0": 10.0})
    mc.update(snap(1, veh("a", 0, 0, speed=0.0)), departed_ids=["a"])          # insertion step: no loss
    for k in range(2, 12):
        mc.update(snap(k, veh("a", 0, 0, speed=13.89 / 2)))
    assert mc.time_loss_of("a") == pytest.approx(10 * DT * 0.5)
    for k in range(12, 22):
        mc.update(snap(k, veh("a", 0, 0, speed=5.0, lane="slow_0")))          # lane limit 10 m/s
    assert mc.time_loss_of("a") == pytest.approx(0.5 + 10 * DT * 0.5)
    mc.update(snap(22, veh("a", 0, 0, speed=20.0)))                            # faster than allowed: 0
    assert mc.time_loss_of("a") == pytest.approx(1.0)


def test_depart_delay_throughput_waiting_and_speeds():
    mc = collector(planned_departures_s={"a": 0.0, "b": 1.0})
    mc.update(snap(31, veh("a", 0, 0, speed=4.0)), departed_ids=["a"], pending=["b", "c"])
    mc.update(snap(32, veh("a", 0, 0, speed=6.0), veh("b", 50, 0, speed=2.0)), departed_ids=["b"], pending=3)
    mc.update(snap(33, veh("b", 50, 0, speed=2.0)), arrived_ids=["a"], pending=0)
    r = mc.result()
    assert r.vehicles_departed == 2 and r.vehicles_arrived == 1 and r.vehicles_waiting_to_enter == 0
    assert r.mean_depart_delay_s == pytest.approx(((3.0 - 0.0) + (3.1 - 1.0)) / 2)
    assert r.mean_depart_delay_incl_waiting_s == r.mean_depart_delay_s          # nobody waits at the end
    mc.update(snap(34, veh("b", 50, 0, speed=2.0)), pending=["b2"])
    mc.planned["b2"] = 1.4
    waiting = mc.result()
    assert waiting.mean_depart_delay_incl_waiting_s == pytest.approx((3.0 + 2.1 + (3.4 - 1.4)) / 3)
    loss_a, loss_b = mc.time_loss_of("a"), mc.time_loss_of("b")
    assert loss_a > 0 and loss_b > 0
    assert waiting.mean_total_delay_s == pytest.approx((3.0 + loss_a + 2.1 + loss_b + (3.4 - 1.4)) / 3)
    assert r.mean_speed_mps == pytest.approx((4 + 6 + 2 + 2) / 4)
    assert r.throughput_veh_per_h == pytest.approx(1 * 3600 / 3.3)
    assert r.vehicles_active_at_end == 1
    assert r.mean_time_loss_arrived_s == pytest.approx(DT * (1 - 6.0 / 13.89))


def test_waiting_delays_are_nan_when_only_a_count_of_waiting_vehicles_is_known():
    mc = collector(planned_departures_s={"a": 0.0})
    mc.update(snap(31, veh("a", 0, 0, speed=4.0)), departed_ids=["a"], pending=2)
    r = mc.result()
    assert r.vehicles_waiting_to_enter == 2
    assert r.mean_depart_delay_s == pytest.approx(3.0)
    assert math.isnan(r.mean_depart_delay_incl_waiting_s) and math.isnan(r.mean_total_delay_s)
    mc.update(snap(32, veh("a", 0, 0, speed=4.0)), pending=0)                  # nobody waits: known again
    assert mc.result().mean_total_delay_s == pytest.approx(3.0 + mc.time_loss_of("a"))


def test_total_delay_is_nan_without_planned_departures():
    mc = collector()
    mc.update(snap(31, veh("a", 0, 0, speed=4.0)), departed_ids=["a"], pending=[])
    assert math.isnan(mc.result().mean_total_delay_s)


def test_abrupt_decelerations_count_episodes_of_the_executed_motion():
    mc = collector()
    x = 0.0
    for k, v in enumerate([10.0, 8.9, 7.8, 7.7, 6.0, 6.0], start=1):
        x += v * DT                                         # positions follow the speeds
        mc.update(snap(k, veh("a", x, 0, speed=v)))
    r = mc.result()
    assert r.abrupt_decelerations == 2       # 10->8.9->7.8 is one episode, 7.7->6.0 another
    assert r.max_decel_mps2 == pytest.approx(17.0)
    # each episode is listed once, at its first step, with the vehicle and its deceleration
    assert [(e[0], e[1]) for e in r.abrupt_deceleration_events] == [("a", pytest.approx(0.2)),
                                                                     ("a", pytest.approx(0.5))]
    assert [e[2] for e in r.abrupt_deceleration_events] == [pytest.approx(11.0), pytest.approx(17.0)]
    assert r.to_json_dict()["abrupt_deceleration_events"][1][0] == "a"


def test_abrupt_deceleration_events_are_capped_but_all_episodes_counted(monkeypatch):
    import sim_bridge.metrics as metrics_module

    monkeypatch.setattr(metrics_module, "MAX_EVENTS", 1)
    mc = collector()
    x = 0.0
    for k, v in enumerate([10.0, 8.9, 8.9, 7.0], start=1):
        x += v * DT
        mc.update(snap(k, veh("a", x, 0, speed=v)))
    r = mc.result()
    assert r.abrupt_decelerations == 2 and len(r.abrupt_deceleration_events) == 1


def test_displacement_noise_of_sumo_positions_is_not_a_deceleration():
    """SUMO-driven car at a constant 10 m/s whose positions jitter by up to 0.15 m/s x dt."""
    mc = collector()
    rng = np.random.default_rng(2)
    x = 0.0
    for k in range(1, 200):
        x += (10.0 + rng.uniform(-0.15, 0.15)) * DT
        mc.update(snap(k, veh("a", x, 0, speed=10.0)))
    r = mc.result()
    assert r.abrupt_decelerations == 0 and r.max_decel_mps2 == pytest.approx(0.0)


def test_abrupt_deceleration_seen_in_displacement_even_if_reported_speed_lags():
    """moveToXY placements: SUMO's reported speed falls at most 9 m/s^2 but the vehicle stopped."""
    mc = collector()
    xs = [0.0, 1.3, 2.6, 2.6, 2.6]
    reported = [13.0, 13.0, 13.0, 12.1, 11.2]
    for k, (x, v) in enumerate(zip(xs, reported, strict=True), start=1):
        mc.update(snap(k, veh("a", x, 0, speed=v)))
    assert mc.result().abrupt_decelerations == 1


def drive(mc, profiles, first_step=1, departed=(), arrived_after=None):
    """Feed ``profiles`` (vehicle id -> executed speeds per step) with positions following the speeds;
    a vehicle's profile ending early is its arrival. Vehicles are 50 m apart sideways (no gaps)."""
    x = dict.fromkeys(profiles, 0.0)
    steps = max(len(v) for v in profiles.values())
    for k in range(steps):
        vehicles = []
        for n, (vid, speeds) in enumerate(profiles.items()):
            if k < len(speeds):
                x[vid] += speeds[k] * DT
                vehicles.append(veh(vid, x[vid], 50.0 * n, speed=speeds[k]))
        gone = [vid for vid, speeds in profiles.items() if k == len(speeds)]
        mc.update(snap(first_step + k, *vehicles), departed_ids=list(profiles) if k == 0 else (),
                  arrived_ids=gone)
    return mc


def brake_wait_go(v=10.0, wait=20):
    """10 m/s, braking at 5 m/s^2 to rest, ``wait`` steps at rest, accelerating back to 10 m/s."""
    down = [v - 0.5 * k for k in range(int(v / 0.5) + 1)]          # ends at exactly 0
    return [v] * 5 + down + [0.0] * wait + down[::-1] + [v] * 5


def test_a_vehicle_that_never_slows_has_no_stop():
    mc = drive(collector(), {"a": [10.0] * 100})
    r = mc.result()
    assert mc.stops_of("a") == 0
    assert r.stops_per_vehicle == 0.0 and r.never_stopped_share == 1.0 and r.stopped_vehicles == 0


def test_braking_to_rest_waiting_and_going_is_one_stop():
    mc = drive(collector(), {"a": brake_wait_go(wait=20)})
    assert mc.stops_of("a") == 1
    assert mc.result().stops_per_vehicle == 1.0


def test_two_stops_count_two():
    mc = drive(collector(), {"a": brake_wait_go() + brake_wait_go(wait=3)})
    assert mc.stops_of("a") == 2


def test_creeping_forward_in_a_queue_below_1_mps_is_the_same_stop():
    """0 -> 0.8 -> 0 m/s, as a car moves up in a queue: no new stop until it drove above 1 m/s."""
    creep = [0.0] * 5 + [0.4, 0.8, 0.8, 0.4] + [0.0] * 5
    mc = drive(collector(), {"a": [10.0, 5.0, 0.0] + creep * 3 + [0.5, 1.5, 3.0, 0.05]})
    assert mc.stops_of("a") == 2            # the stop from 10 m/s and the one after 3 m/s


def test_a_vehicle_inserted_at_rest_counts_no_stop_until_it_has_driven():
    """Inserted at rest (a queue reaching the entry), it waits, then drives: no stop; once it has
    driven above 1 m/s, coming to rest again is a stop."""
    mc = drive(collector(), {"a": [0.0] * 30 + [0.5 * k for k in range(1, 21)] + [10.0] * 10})
    assert mc.stops_of("a") == 0
    mc2 = drive(collector(), {"a": [0.0] * 30 + [0.5, 1.0, 1.5, 1.0, 0.5, 0.0, 0.0]})
    assert mc2.stops_of("a") == 1


def test_a_placed_vehicle_stops_by_its_displacement():
    """moveToXY: the placements stop the car while SUMO's reported speed still falls at 9 m/s^2."""
    mc = collector()
    xs = [0.0, 1.3, 2.6, 2.6, 2.6, 2.6]
    reported = [13.0, 13.0, 13.0, 12.1, 11.2, 10.3]
    for k, (x, v) in enumerate(zip(xs, reported, strict=True), start=1):
        mc.update(snap(k, veh("a", x, 0, speed=v)))
    assert mc.stops_of("a") == 1


def test_stop_figures_are_over_every_vehicle_that_entered():
    """Arrived and still-active vehicles alike: a arrives after one stop, b is still in the network
    with two, c never stopped."""
    mc = drive(collector(), {"a": brake_wait_go(),
                             "b": brake_wait_go() + brake_wait_go() + [10.0] * 20,
                             "c": [10.0] * 30})
    r = mc.result()
    assert r.vehicles_arrived == 2 and r.vehicles_active_at_end == 1
    assert [mc.stops_of(v) for v in "abc"] == [1, 2, 0]
    assert r.stops_per_vehicle == pytest.approx(1.0)
    assert r.never_stopped_share == pytest.approx(1 / 3)
    assert r.stopped_vehicles == 2


def test_stop_figures_before_any_vehicle_are_nan_and_null_in_json():
    r = collector().result()
    assert math.isnan(r.stops_per_vehicle) and math.isnan(r.never_stopped_share) and r.stopped_vehicles == 0
    d = r.to_json_dict()
    assert d["stops_per_vehicle"] is None and d["never_stopped_share"] is None


def test_gap_violations_count_pair_episodes_and_min_gap():
    mc = collector()
    for k, g in enumerate([2.0, 1.4, 1.2, 2.0, 1.0], start=1):
        mc.update(snap(k, veh("a", 0.0, 0.0), veh("b", -5.0 - g, 0.0)))
    r = mc.result()
    assert r.gap_violations == 2
    assert r.min_gap_m == pytest.approx(1.0)


def test_queue_at_min_gap_is_not_a_violation():
    mc = collector()
    queue = [veh(f"q{k}", -7.5 * k, 0.0) for k in range(30)]
    queue += [veh(f"p{k}", -7.5 * k, 3.5) for k in range(30)]
    mc.update(snap(1, *queue))
    r = mc.result()
    assert r.gap_violations == 0 and r.min_gap_m == pytest.approx(1.7)


def test_timeseries_every_ten_seconds_is_eqs_3_and_4():
    mc = collector()
    for k in range(1, 251):
        mc.update(snap(k, veh("a", 0, 0, speed=13.89), veh("b", 100, 0, speed=0.0)),
                  departed_ids=["a", "b"] if k == 1 else ())
    rows = mc.timeseries_rows()
    assert [r.time_s for r in rows] == [10.0, 20.0]
    assert rows[0].active_vehicles == 2 and rows[0].mean_speed_mps == pytest.approx(13.89 / 2)
    assert rows[0].mean_time_loss_s == pytest.approx((0.0 + 99 * DT) / 2)


def test_json_has_the_issue_fields_and_nulls_for_nan():
    d = collector().result().with_wall_time(2.0).to_json_dict()
    for key in ("controller", "layout", "density", "seed", "duration_s", "vehicles_departed",
                "vehicles_arrived", "vehicles_waiting_to_enter", "mean_time_loss_s", "mean_depart_delay_s",
                "mean_depart_delay_incl_waiting_s", "mean_total_delay_s",
                "mean_speed_mps", "throughput_veh_per_h", "gap_violations", "min_gap_m",
                "abrupt_decelerations", "stops_per_vehicle", "never_stopped_share", "stopped_vehicles",
                "wall_time_s", "real_time_factor"):
        assert key in d
    assert d["mean_time_loss_s"] is None and d["wall_time_s"] == 2.0
    assert (d["demand_scale"], d["demand_reading"]) == (1.0, "lanes-per-direction")


def test_json_names_the_demand_of_the_scenario():
    from sim_bridge.scenario import ScenarioSpec

    spec = ScenarioSpec(demand_scale=0.5, demand_scaling="lanes-per-movement")
    d = MetricsCollector(spec, 13.89, DT).result().to_json_dict()
    assert (d["density"], d["demand_scale"], d["demand_reading"]) == ("MedD", 0.5, "lanes-per-movement")


def test_bad_collector_arguments():
    with pytest.raises(ValueError):
        MetricsCollector(META, 0.0, DT)
    with pytest.raises(ValueError):
        MetricsCollector(META, 13.89, math.nan)


def test_reported_speed_clamped_on_an_internal_lane_is_not_a_deceleration():
    """SUMO clamps a moveToXY vehicle's reported speed to an internal lane's speed (6.62 m/s on a
    right turn) on entering it; the positions show a steady ~11 m/s: no abrupt deceleration."""
    mc = collector()
    x = 0.0
    for k, reported in enumerate([11.1, 11.1, 11.1, 6.62, 6.62], start=1):
        x += 11.1 * DT
        mc.update(snap(k, veh("a", x, 0, speed=reported)))
    r = mc.result()
    assert r.abrupt_decelerations == 0
    assert r.max_decel_mps2 < 1.0


def test_placed_vehicle_on_a_curve_is_measured_by_its_displacement():
    """A moveToXY vehicle on a curved internal lane: SUMO's reported speed (along the lane shape)
    wanders around the motion (0.8 m/s off at one step); the positions brake at <= 5.7 m/s^2. Mixing
    the two series read as a 9 m/s^2 brake before; once placed, the displacement is the speed."""
    mc = collector()
    x = 0.0
    moved = [6.54, 6.09, 5.64, 5.19, 4.62, 4.17]
    reported = [6.54, 6.04, 5.59, 5.99, 5.09, 4.19]
    for k, (v, rep) in enumerate(zip(moved, reported, strict=True), start=1):
        x += v * DT
        mc.update(snap(k, veh("a", x, 0, speed=rep)))
    r = mc.result()
    assert r.abrupt_decelerations == 0
    assert r.max_decel_mps2 == pytest.approx((5.19 - 4.62) / DT)


def test_sideways_lane_change_jump_is_not_a_speed_change():
    """SUMO's default lane change moves a car 3.5 m sideways in one step: no longitudinal motion."""
    mc = collector()
    x = 0.0
    for k in range(1, 12):
        x += 10.0 * DT
        y = 3.5 if k >= 6 else 0.0
        speed = 10.0 if k != 3 else 11.0          # one disagreement makes the vehicle count as placed
        mc.update(snap(k, veh("a", x, y, speed=speed)))
    r = mc.result()
    assert r.abrupt_decelerations == 0 and r.max_decel_mps2 < 1e-6


def test_turning_vehicle_whose_body_axis_lags_its_motion_is_not_braking():
    """In a tight turn the body axis (rear following the front) and the front bumper's motion differ
    by up to L / R: 35 degrees at R = 7 m. The speed is the displacement, not its part along the axis."""
    mc = collector()
    x = y = 0.0
    for k in range(1, 12):
        direction = 0.1 * k                            # the front turns 0.1 rad per step at 4 m/s
        x += 4.0 * DT * math.cos(direction)
        y += 4.0 * DT * math.sin(direction)
        heading = direction - 0.6                      # the body axis lags by 0.6 rad (34 deg)
        mc.update(snap(k, veh("a", x, y, heading=heading, speed=5.0)))   # SUMO reports 5: placed
    r = mc.result()
    assert r.abrupt_decelerations == 0 and r.max_decel_mps2 < 1e-6


def test_lane_transition_blip_of_a_sumo_driven_car_is_no_abrupt_deceleration():
    """SUMO's displacement differs by 0.34 m/s at a lane transition: the car counts as placed from
    then on, and the blip (3.4 m/s^2 each way) stays far below the abrupt threshold."""
    mc = collector()
    x = 0.0
    for k in range(1, 40):
        x += (10.0 + (0.34 if k == 20 else 0.0)) * DT
        mc.update(snap(k, veh("a", x, 0, speed=10.0)))
    r = mc.result()
    assert r.abrupt_decelerations == 0 and r.max_decel_mps2 == pytest.approx(3.4, abs=1e-6)


def test_first_step_of_a_new_plan_reads_the_displacement():
    """moveToXY car braking at 6 m/s^2 whose reported speed is 0.3 m/s high in one step (the first
    step of a new plan): 0.5 m/s of tolerance read it as a 9 m/s^2 brake."""
    mc = collector()
    x = 0.0
    moved = [4.69, 4.09, 3.48, 2.95, 2.65, 2.05, 1.45]
    reported = [4.69, 4.09, 3.48, 2.94, 2.97, 2.07, 1.45]
    for k, (v, rep) in enumerate(zip(moved, reported, strict=True), start=1):
        x += v * DT
        mc.update(snap(k, veh("a", x, 0, speed=rep)))
    r = mc.result()
    assert r.abrupt_decelerations == 0 and r.max_decel_mps2 == pytest.approx(6.1, abs=0.01)
