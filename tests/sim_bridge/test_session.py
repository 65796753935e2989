"""SumoSession and run_offline on short libsumo runs (in-process; one session at a time)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import pytest

from dsip_ros.types import MODE_SUMO, MODE_TRAJECTORY, VehicleCommand
from sim_bridge import validation as v
from sim_bridge.errors import SessionError
from sim_bridge.metrics import MetricsCollector
from sim_bridge.offline import run_offline, run_offline_detailed
from sim_bridge.scenario import FIXED_PROGRAM_ID
from sim_bridge.session import RELEASED_MIN_GAP_M, RELEASED_TAU_S, SumoSession

libsumo = pytest.importorskip("libsumo")


def _steps(session: SumoSession, n: int):
    r = None
    for _ in range(n):
        r = session.step()
    return r


def test_states_after_each_step_and_fixed_time_program(make_scenario):
    files = make_scenario(lanes_per_direction=2, density="MedD", duration_s=60.0)
    planned = files.planned_departures()
    with SumoSession(files) as s:
        assert libsumo.trafficlight.getProgram("C") == FIXED_PROGRAM_ID
        lanes = {lane.lane_id for lane in s.intersection_map().lanes}
        assert s.intersection_map().network_id == f"layout4-{files.spec.cache_key()}"
        seen, arrived = set(), set()
        for k in range(1, 601):
            r = s.step()
            snap = r.snapshot
            assert snap.step == k == s.step_index and snap.time_s == pytest.approx(k * 0.1)
            ids = {veh.id for veh in snap.vehicles}
            assert set(r.departed_ids) <= ids and not (set(r.arrived_ids) & ids)
            seen |= set(r.departed_ids)
            arrived |= set(r.arrived_ids)
            for veh in snap.vehicles:
                assert veh.is_finite() and veh.lane_id in lanes and -math.pi < veh.heading_rad <= math.pi
                assert veh.route_edges[veh.route_index] in veh.lane_id or veh.lane_id.startswith(":")
                assert veh.length_m == pytest.approx(5.0) and veh.width_m == pytest.approx(1.8)
                assert veh.speed_mps >= 0
        assert seen <= set(planned) and len(seen) > 20
        assert s.next_step_index == 601
        assert s.pending_departures() == r.pending_ids == tuple(libsumo.simulation.getPendingVehicles())
        assert r.pending == len(r.pending_ids) > 0          # 4-lane MedD: lane 0 is beyond capacity


def test_trajectory_command_moves_exactly_and_release_returns_to_sumo(make_scenario):
    files = make_scenario(lanes_per_direction=2, density="LowD", duration_s=60.0, controller="dsip")
    with SumoSession(files) as s:
        r = _steps(s, 100)
        target = next(veh for veh in r.snapshot.vehicles
                      if veh.lane_id.endswith("_in_0") and 5 < veh.speed_mps < 12.5)
        vid = target.id
        state = target
        for _ in range(5):
            nx = state.x_m + 1.2 * math.cos(state.heading_rad)
            ny = state.y_m + 1.2 * math.sin(state.heading_rad)
            out = s.apply_command(VehicleCommand(vid, s.next_step_index, MODE_TRAJECTORY, nx, ny,
                                                 state.heading_rad, 12.0))
            assert out.accepted, out
            state = next(veh for veh in s.step().snapshot.vehicles if veh.id == vid)
            assert (state.x_m, state.y_m) == pytest.approx((nx, ny), abs=1e-6)
            # speed from displacement (SUMO would cap a drop at 9 m/s^2, hence a target below 12.5)
            assert state.speed_mps == pytest.approx(12.0, abs=1e-6)
            assert state.route_edges == target.route_edges                # route kept
        assert libsumo.vehicle.getLaneChangeMode(vid) == 0
        assert s.apply_command(VehicleCommand(vid, s.next_step_index, MODE_SUMO, reason="test")).accepted
        state = next(veh for veh in s.step().snapshot.vehicles if veh.id == vid)
        assert libsumo.vehicle.getLaneChangeMode(vid) == 1621
        # and keeps the planner's short headway under SUMO's car-following
        assert libsumo.vehicle.getTau(vid) == pytest.approx(RELEASED_TAU_S)
        assert libsumo.vehicle.getMinGap(vid) == pytest.approx(RELEASED_MIN_GAP_M)
        assert state.speed_mps <= 12.0 + 2.6 * 0.1 + 1e-6           # SUMO's accel limit applies again
        assert s.metrics_summary()["accepted_commands"] == 6


def test_bad_commands_are_rejected_counted_and_the_run_goes_on(make_scenario):
    files = make_scenario(lanes_per_direction=2, density="MedD", duration_s=60.0, controller="dsip")
    with SumoSession(files) as s:
        r = _steps(s, 150)
        while not r.arrived_ids:
            r = s.step()
        gone = r.arrived_ids[0]
        veh = r.snapshot.vehicles[0]
        nxt = s.next_step_index
        bad = [
            (VehicleCommand(veh.id, nxt, MODE_TRAJECTORY, math.nan, veh.y_m), v.REASON_NONFINITE),
            (VehicleCommand(veh.id, nxt, MODE_TRAJECTORY, veh.x_m, math.inf), v.REASON_NONFINITE),
            (VehicleCommand("no-such-vehicle", nxt, MODE_TRAJECTORY, 0.0, 0.0), v.REASON_UNKNOWN_VEHICLE),
            (VehicleCommand(gone, nxt, MODE_TRAJECTORY, 0.0, 0.0), v.REASON_DEPARTED_VEHICLE),
            (VehicleCommand(veh.id, nxt, MODE_TRAJECTORY, 5000.0, 0.0), v.REASON_OFF_MAP),
            (VehicleCommand(veh.id, nxt, MODE_TRAJECTORY, veh.x_m + 30.0, veh.y_m), v.REASON_IMPOSSIBLE_JUMP),
            (VehicleCommand(veh.id, nxt - 1, MODE_TRAJECTORY, veh.x_m, veh.y_m), v.REASON_WRONG_STEP),
        ]
        for cmd, reason in bad:
            out = s.apply_command(cmd)
            assert not out.accepted and out.reason == reason
        counts = s.metrics_summary()["rejections_by_reason"]
        assert counts[v.REASON_NONFINITE] == 2 and counts[v.REASON_OFF_MAP] == 1
        assert s.metrics_summary()["rejected_commands"] == len(bad)
        before = {x.id: (x.x_m, x.y_m) for x in r.snapshot.vehicles}
        r2 = s.step()                                                         # the simulation goes on
        assert r2.snapshot.step == nxt
        moved = next(x for x in r2.snapshot.vehicles if x.id == veh.id)
        assert math.dist((moved.x_m, moved.y_m), before[veh.id]) < 2.0        # nothing was applied


def test_lifecycle_errors(make_scenario):
    files = make_scenario(lanes_per_direction=1, density="MinD", duration_s=60.0)
    s = SumoSession(files)
    with pytest.raises(SessionError, match="start"):
        s.step()
    s.start()
    own_dir = s.tripinfo_file.parent                            # no output_dir: a temporary one
    try:
        with pytest.raises(SessionError, match="another SumoSession"):
            SumoSession(files).start()
        s.step()
        assert own_dir.is_dir()
    finally:
        s.close()
    assert not own_dir.exists()                                 # removed with the session
    s.close()                                                   # idempotent
    with pytest.raises(SessionError):
        s.start()
    with pytest.raises(SessionError):
        s.step()
    with SumoSession(files) as again:                           # a new one may start after close
        assert again.step().snapshot.step == 1


@pytest.mark.slow
def test_time_loss_and_depart_delay_match_tripinfo(make_scenario, tmp_path):
    files = make_scenario(lanes_per_direction=2, density="MedD", duration_s=150.0, seed=4)
    s = SumoSession(files, output_dir=tmp_path)
    s.start()
    try:
        mc = MetricsCollector.for_session(s)
        for _ in range(1500):
            r = s.step()
            mc.update(r.snapshot, r.departed_ids, r.arrived_ids, r.pending_ids, r.sumo_warnings)
        still_waiting = s.pending_departures()
    finally:
        s.close()
    root = ET.parse(tmp_path / "tripinfo.xml").getroot()
    compared = 0
    delays = []
    totals = []                                                 # departDelay + timeLoss per inserted vehicle
    for ti in root.iter("tripinfo"):
        vid = ti.get("id")
        if float(ti.get("depart", "-1")) < 0:
            continue                                            # never inserted
        assert mc.time_loss_of(vid) == pytest.approx(float(ti.get("timeLoss")), abs=0.05), vid
        delays.append(float(ti.get("departDelay")))
        totals.append(float(ti.get("departDelay")) + float(ti.get("timeLoss")))
        compared += 1
    assert compared > 100
    result = mc.result()
    assert result.mean_depart_delay_s == pytest.approx(sum(delays) / len(delays), abs=1e-6)
    # the vehicles still waiting to enter are not in tripinfo: their delay so far is now - planned
    planned = files.planned_departures()
    waiting = [result.simulated_s - planned[v] for v in still_waiting]
    assert len(waiting) > 50                                    # 4-lane MedD saturates: the case that matters
    expected = (sum(totals) + sum(waiting)) / (len(totals) + len(waiting))
    assert result.mean_total_delay_s == pytest.approx(expected, abs=0.05)


@pytest.mark.slow
def test_fixed_time_medd_has_no_gap_violations(make_scenario):
    m = run_offline(make_scenario(lanes_per_direction=2, density="MedD", duration_s=120.0, seed=0))
    assert m.vehicles_departed > 100 and m.vehicles_arrived > 50
    assert m.gap_violations == 0 and m.sumo_collisions == 0
    assert m.min_gap_m > 1.5


@pytest.mark.slow
def test_unregulated_junction_shows_conflicts_at_high_density(make_scenario):
    """The seed's Fig. 1a: SUMO on an unregulated junction lets footprints come within 1.5 m inside it."""
    m = run_offline(make_scenario(lanes_per_direction=2, density="HigD", duration_s=120.0, seed=0,
                                  controller="sumo-unregulated"))
    assert m.gap_violations_in_junction > 0
    assert m.min_gap_m == 0.0                                    # footprints actually overlap
    assert m.sumo_collisions > 0                                 # and SUMO registers the contact itself


@pytest.mark.slow
def test_same_seed_gives_identical_metrics(make_scenario):
    def run(seed):
        out = run_offline_detailed(make_scenario(lanes_per_direction=2, density="HigD", duration_s=60.0,
                                                 seed=seed, controller="sumo-unregulated"))
        d = out.metrics.to_json_dict()
        d.pop("wall_time_s")
        d.pop("real_time_factor")
        return d, out.timeseries

    a, b, c = run(7), run(7), run(8)
    assert a == b
    assert a[0] != c[0]


def test_offline_cli_writes_metrics_and_timeseries(tmp_path, monkeypatch, capsys):
    import csv
    import json

    from sim_bridge import offline

    monkeypatch.setenv("DSIP_SCENARIO_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "run"
    assert offline.main(["--layout", "4", "--density", "LowD", "--duration", "25", "--out", str(out)]) == 0
    data = json.loads((out / "metrics.json").read_text())
    assert data["controller"] == "fixed-time" and data["layout"] == 4 and data["simulated_s"] == 25.0
    assert data["vehicles_departed"] > 0 and data["real_time_factor"] > 0
    rows = list(csv.DictReader((out / "timeseries.csv").open()))
    assert [float(r["time_s"]) for r in rows] == [10.0, 20.0]
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["density"] == "LowD"


def test_driving_a_movement_chain_with_movetoxy_follows_internal_lanes(make_scenario):
    """What the DSIP executors do: place a vehicle along its chain polyline every step (10 m/s)."""
    import numpy as np

    from sim_bridge.netmap import chain_polyline, movement_lane_chains

    files = make_scenario(lanes_per_direction=3, density="MinD", duration_s=60.0, controller="dsip")
    with SumoSession(files) as s:
        imap = s.intersection_map()
        r = s.step()
        while not any(x.id.startswith("NL") for x in r.snapshot.vehicles):
            r = s.step()
        veh = next(x for x in r.snapshot.vehicles if x.id.startswith("NL"))
        chain = next(c for c in movement_lane_chains(imap)
                     if c[0] == veh.lane_id and imap.lane(c[-1]).edge_id == veh.route_edges[-1])
        poly = np.array(chain_polyline(imap, chain))
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poly, axis=0).T))])
        pos = math.hypot(veh.x_m - poly[0, 0], veh.y_m - poly[0, 1])
        lanes_seen = [veh.lane_id]
        state = veh
        while pos + 1.5 < cum[-1]:
            pos += 1.0
            x, y = np.interp(pos, cum, poly[:, 0]), np.interp(pos, cum, poly[:, 1])
            xa, ya = np.interp(pos + 0.5, cum, poly[:, 0]), np.interp(pos + 0.5, cum, poly[:, 1])
            cmd = VehicleCommand(veh.id, s.next_step_index, MODE_TRAJECTORY, float(x), float(y),
                                 math.atan2(ya - y, xa - x), 10.0)
            out = s.apply_command(cmd)
            assert out.accepted, out
            state = next(w for w in s.step().snapshot.vehicles if w.id == veh.id)
            assert math.hypot(state.x_m - x, state.y_m - y) < 1e-3
            if lanes_seen[-1] != state.lane_id:
                lanes_seen.append(state.lane_id)
        assert tuple(lanes_seen) == chain                      # entry lane, internal lane(s), exit lane
        assert state.route_index == 1 and state.route_edges == veh.route_edges


def test_release_hands_over_at_the_executed_speed(make_scenario):
    """SUMO's own speed lags moveToXY placements; a released vehicle continues from the speed it was
    really moving at (displacement / dt), not from SUMO's lagging speed."""
    files = make_scenario(lanes_per_direction=2, density="LowD", duration_s=60.0, controller="dsip")
    with SumoSession(files) as s:
        r = _steps(s, 100)
        target = next(veh for veh in r.snapshot.vehicles
                      if veh.lane_id.endswith("_in_0") and veh.speed_mps > 10.0)
        vid, state = target.id, target
        for _ in range(3):   # placed 0.4 m per step: 4 m/s, far below what SUMO believes
            nx = state.x_m + 0.4 * math.cos(state.heading_rad)
            ny = state.y_m + 0.4 * math.sin(state.heading_rad)
            assert s.apply_command(VehicleCommand(vid, s.next_step_index, MODE_TRAJECTORY, nx, ny,
                                                  state.heading_rad, 4.0)).accepted
            state = next(veh for veh in s.step().snapshot.vehicles if veh.id == vid)
        assert s.apply_command(VehicleCommand(vid, s.next_step_index, MODE_SUMO, reason="test")).accepted
        after = next(veh for veh in s.step().snapshot.vehicles if veh.id == vid)
        moved_m = math.hypot(after.x_m - state.x_m, after.y_m - state.y_m)
        assert after.speed_mps <= 4.0 + 2.6 * 0.1 + 1e-6
        assert moved_m / 0.1 <= 4.0 + 2.6 * 0.1 + 1e-3


def test_a_failed_start_is_a_clear_error_and_leaves_no_files(make_scenario):
    files = make_scenario(lanes_per_direction=1, density="MinD", duration_s=60.0)
    s = SumoSession(files, extra_args=("--no-such-option", "1"))
    with pytest.raises(SessionError, match="SUMO failed to start"):
        s.start()
    assert not s.tripinfo_file.parent.exists()
    with SumoSession(files) as again:                           # libsumo is usable afterwards
        assert again.step().snapshot.step == 1


def test_sumo_counts_only_physical_contact_as_a_collision(make_scenario):
    """A follower placed 1.7 m behind its leader (inside SUMO's 2.5 m minGap, outside the planner's
    clearance) is no collision for SUMO (``--collision.mingap-factor 0``); one placed into it is."""
    files = make_scenario(lanes_per_direction=2, density="MedD", duration_s=60.0)
    with SumoSession(files) as s:
        r = _steps(s, 300)
        queue = sorted((veh for veh in r.snapshot.vehicles
                        if veh.lane_id == "W_in_1" and veh.speed_mps < 0.1), key=lambda veh: -veh.x_m)
        assert len(queue) >= 2, "expected a queue at the red light of W_in_1 at 30 s"
        leader_id, follower_id = queue[0].id, queue[1].id

        def place(snapshot, gap_m):
            lead = next(veh for veh in snapshot.vehicles if veh.id == leader_id)
            back = lead.length_m + gap_m
            x = lead.x_m - back * math.cos(lead.heading_rad)
            y = lead.y_m - back * math.sin(lead.heading_rad)
            out = s.apply_command(VehicleCommand(follower_id, s.next_step_index, MODE_TRAJECTORY, x, y,
                                                 lead.heading_rad, 0.0))
            assert out.accepted, out
            return s.step()

        r = place(r.snapshot, 1.7)
        assert r.sumo_warnings.collisions == 0
        r = place(r.snapshot, -1.0)                             # 1 m into the leader's rear
        assert r.sumo_warnings.collisions == 1


def test_warning_lines_split_across_reads_are_counted_once():
    import re

    from sim_bridge.session import WarningLineCounter

    log = "".join(f"Warning: Vehicle 'v{k}' performs emergency braking on lane 'e_0', time={k}.0.\n"
                  f"Warning: Teleporting vehicle 'w{k}'.\n" for k in range(3))
    log += "Warning: Vehicle 'last' performs emergency braking"            # SUMO closed mid-line
    for cut in range(len(log) + 1):
        for cut2 in (cut, (cut + len(log)) // 2):
            c = WarningLineCounter(re.compile("performs emergency braking"))
            n = c.feed(log[:cut]) + c.feed(log[cut:cut2])
            assert n <= 3
            assert n + c.finish(log[cut2:]) == 4
    c = WarningLineCounter(re.compile("emergency"))
    assert (c.feed(""), c.finish()) == (0, 0)


def test_the_warnings_sumo_logs_in_its_last_block_are_counted_at_close(make_scenario, tmp_path):
    # SUMO writes its message log in buffered blocks: the steps read what has reached the file, and
    # the last block only when SUMO closes. Vehicles stopped dead in front of fast followers make
    # the followers brake harder than they can, which SUMO reports as emergency braking
    files = make_scenario(lanes_per_direction=2, density="MedD", duration_s=60.0, controller="dsip")
    s = SumoSession(files, output_dir=tmp_path)
    stepped = 0
    with s:
        r = _steps(s, 150)
        frozen = []
        for veh in r.snapshot.vehicles:
            leader = libsumo.vehicle.getLeader(veh.id, 30.0)       # (id, gap), None or ("", -1): none
            if leader and leader[0] and veh.speed_mps > 8 and not veh.lane_id.startswith(":"):
                frozen.append(leader[0])
        frozen = frozen[:6]
        assert frozen
        for _ in range(30):
            for st in r.snapshot.vehicles:
                if st.id in frozen:
                    s.apply_command(VehicleCommand(st.id, s.next_step_index, MODE_TRAJECTORY, st.x_m, st.y_m,
                                                   st.heading_rad, 0.0))
            r = s.step()
            stepped += r.sumo_warnings.emergency_braking
    in_file = (tmp_path / "sumo-messages.log").read_text().count("performs emergency braking")
    assert in_file > 0
    assert stepped + s.warnings_at_close.emergency_braking == s.total_warnings.emergency_braking == in_file
    s.close()                                                    # idempotent: nothing counted twice
    assert s.total_warnings.emergency_braking == in_file
