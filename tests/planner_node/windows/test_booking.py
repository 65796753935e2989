"""Space-time windows on a synthetic junction: movements 0 and 2 run side by side (no shared zone),
movement 1 crosses both."""

import numpy as np
import pytest

from planner_node.windows.booking import Approach, SlotBook, WindowSettings
from planner_node.windows.profiles import MIN_CRUISE_MPS

INF = np.inf
ZONE_IN = np.array([[INF, 2.0, INF], [3.0, INF, 0.0], [INF, 6.0, INF]])
ZONE_OUT = np.array([[-INF, 9.0, -INF], [10.0, -INF, 7.0], [-INF, 13.0, -INF]])
STOP = np.array([1.5, -0.5, 5.5])
EXIT = np.array([12.0, 12.0, 12.0])
CLEAR = np.array([17.0, 17.0, 18.0])
CRUISE = np.array([13.89, 13.89, 13.89])
V = 13.89


def book(**settings) -> SlotBook:
    return SlotBook(ZONE_IN, ZONE_OUT, STOP, CLEAR, CRUISE, EXIT, WindowSettings(**settings))


def approach(vid, movement, u, v=V, lane=None, leader=-1):
    return Approach(vid, movement, u, v, V, lane or f"lane{movement}", leader)


def windows_disjoint(slots: SlotBook, margin: float) -> bool:
    bs = list(slots.bookings.values())
    for i, a in enumerate(bs):
        for b in bs[i + 1:]:
            wa, wb = a.windows.get(b.movement), b.windows.get(a.movement)
            if wa is None or wb is None:
                continue
            if wa[0] < wb[1] + margin - 1e-6 and wb[0] < wa[1] + margin - 1e-6:
                return False
    return True


def test_two_crossing_vehicles_get_disjoint_windows_and_the_later_one_arrives_at_speed():
    slots = book(margin_s=0.6)
    view = slots.update(0.0, [approach("a", 0, -100.0), approach("b", 1, -101.0)])
    first, second = sorted(slots.bookings.values(), key=lambda bk: bk.arrival_s)
    assert first.windows[second.movement][1] + 0.6 <= second.windows[first.movement][0] + 1e-6
    assert first.arrival_s == pytest.approx(first.free_arrival_s)
    assert second.arrival_s > second.free_arrival_s
    assert not view.stopping.any()
    # the second slowed upstream instead of stopping: at its first zone it is faster than a crawl
    assert float(second.profile.v_at(second.arrival_s)) > MIN_CRUISE_MPS
    assert view.booked.all() and view.rebooked_now == 2


def test_compatible_movements_cross_together():
    slots = book()
    slots.update(0.0, [approach("a", 0, -100.0), approach("c", 2, -100.0)])
    a, c = slots.bookings["a"], slots.bookings["c"]
    assert a.arrival_s == pytest.approx(a.free_arrival_s)
    assert c.arrival_s == pytest.approx(c.free_arrival_s)


def test_a_long_delay_stops_the_vehicle_at_its_line():
    slots = book()
    cross = [approach(f"x{i}", 1, -20.0 - 12.0 * i, lane=f"l{i}") for i in range(12)]
    slots.update(0.0, cross)
    view = slots.update(0.0, [*cross, approach("a", 0, -20.0, v=5.0)])
    assert view.kept_now == 12
    assert windows_disjoint(slots, slots.settings.margin_s)
    assert view.stopping.any()
    stopper = next(b for b in slots.bookings.values() if b.stops)
    prof = stopper.profile
    waits = np.nonzero((prof.v_mps[:-1] == 0) & (prof.a_mps2[:-1] == 0))[0]
    assert len(waits) == 1
    t_go = prof.t_s[waits[0] + 1]
    assert float(prof.u_at(np.arange(0, t_go, 0.1)).max()) <= STOP[stopper.movement] + 1e-6
    assert float(prof.u_at(t_go)) == pytest.approx(STOP[stopper.movement], abs=1e-6)


def test_a_follower_enters_after_its_leader_by_the_headway():
    slots = book(headway_s=1.2)
    slots.update(0.0, [approach("lead", 0, -60.0), approach("f", 0, -68.0, leader=0)])
    lead, f = slots.bookings["lead"], slots.bookings["f"]
    assert float(f.profile.t_at(0.0)) >= float(lead.profile.t_at(0.0)) + 1.2 - 1e-6


def test_bookings_are_kept_while_vehicles_drive_them_and_redone_when_one_falls_behind():
    slots = book()
    slots.update(0.0, [approach("a", 0, -100.0), approach("b", 1, -101.0)])
    a, b = slots.bookings["a"], slots.bookings["b"]
    t = 0.4
    on = [approach("a", 0, float(a.u_at(t)), float(a.profile.v_at(t))),
          approach("b", 1, float(b.u_at(t)), float(b.profile.v_at(t)))]
    view = slots.update(t, on)
    assert view.kept_now == 2 and view.rebooked_now == 0
    behind = [on[0], approach("b", 1, float(b.u_at(t)) - 20.0, 3.0)]
    view = slots.update(0.8, behind)
    assert view.rebooked_now >= 1
    assert windows_disjoint(slots, slots.settings.margin_s)


def test_a_vehicle_that_cannot_stop_keeps_its_way_and_the_other_is_booked_after_it():
    slots = book()
    slots.update(0.0, [approach("far", 1, -40.0)])
    # a vehicle appears (a restarted planner, say) 5 m before its zone at full speed
    slots.update(0.4, [approach("far", 1, -40.0 + 0.4 * V), approach("close", 0, -3.0)])
    close, far = slots.bookings["close"], slots.bookings["far"]
    assert close.committed
    assert far.windows[0][0] >= close.windows[1][1] + slots.settings.margin_s - 1e-6


def test_fcfs_and_batch_policies_both_give_disjoint_windows():
    rng = np.random.default_rng(3)
    for policy in ("fcfs", "batch"):
        slots = book(policy=policy)
        aps = [approach(f"v{i}", int(rng.integers(0, 3)), float(-rng.uniform(40, 200)), lane=f"l{i}")
               for i in range(25)]
        slots.update(0.0, aps)
        assert windows_disjoint(slots, slots.settings.margin_s)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="policy"):
        WindowSettings(policy="fifo")
    with pytest.raises(ValueError, match="margin_s"):
        WindowSettings(margin_s=-1.0)
    with pytest.raises(ValueError, match="finite time"):
        book().update(float("nan"), [])


def test_no_lock_up_vehicles_driving_their_bookings_all_cross_and_never_share_a_zone():
    """Vehicles arrive on all three movements for 120 s and drive exactly their booked profiles
    (re-planned every 0.4 s); every one of them clears the junction, windows stay disjoint, and
    no two fronts of crossing movements are ever inside a shared zone at once."""
    rng = np.random.default_rng(0)
    slots = book()
    arrivals = sorted((float(t), int(rng.integers(0, 3))) for t in rng.uniform(0, 120, 90))
    state: dict[str, tuple[int, float, float, str]] = {}   # id -> movement, u, v, lane
    done: set[str] = set()
    dt = 0.4
    t = 0.0
    nxt = 0
    while t < 400.0 and (nxt < len(arrivals) or state):
        while nxt < len(arrivals) and arrivals[nxt][0] <= t:
            k = arrivals[nxt][1]
            state[f"v{nxt}"] = (k, -150.0, V, f"in{k}")
            nxt += 1
        ids = sorted(state, key=lambda vid: -state[vid][1])
        lanes: dict[str, int] = {}
        aps = []
        for i, vid in enumerate(ids):
            k, u, v, lane = state[vid]
            aps.append(Approach(vid, k, u, v, V, lane, lanes.get(lane, -1)))
            lanes[lane] = i
        view = slots.update(t, aps)
        assert windows_disjoint(slots, slots.settings.margin_s - 1e-3)
        for i, vid in enumerate(ids):
            prof = view.profiles[i]
            k = state[vid][0]
            u, v = float(prof.u_at(dt)), float(prof.v_at(dt))
            if u > CLEAR[k] + 5:
                del state[vid]
                done.add(vid)
            else:
                state[vid] = (k, u, v, state[vid][3])
        # fronts of crossing movements never share a zone
        inside = [(k, u) for k, u, _, _ in state.values()]
        for i, (ki, ui) in enumerate(inside):
            for kj, uj in inside[i + 1:]:
                if np.isfinite(ZONE_IN[ki, kj]):
                    assert not (ZONE_IN[ki, kj] < ui < ZONE_OUT[ki, kj]
                                and ZONE_IN[kj, ki] < uj < ZONE_OUT[kj, ki])
        t += dt
    assert len(done) == len(arrivals)


def test_a_follower_keeps_its_booking_when_its_rebooked_leader_stays_ahead_of_it():
    """Incremental booking: a vehicle booked again does not drag every vehicle behind it along;
    a follower is booked again only where its booking no longer keeps behind the new one."""
    slots = book(headway_s=1.2)
    lane = [approach("lead", 0, -60.0, lane="in"), approach("near", 0, -75.0, lane="in", leader=0),
            approach("far", 0, -190.0, lane="in", leader=1)]
    slots.update(0.0, lane)
    t = 0.4
    on = {vid: (float(bk.u_at(t)), float(bk.profile.v_at(t))) for vid, bk in slots.bookings.items()}
    # the leader fell 2 m behind its booking, at 10 m/s: booked again, later
    moved = [approach("lead", 0, on["lead"][0] - 2.0, 10.0, lane="in"),
             approach("near", 0, *on["near"], lane="in", leader=0),
             approach("far", 0, *on["far"], lane="in", leader=1)]
    view = slots.update(t, moved)
    changed = dict(zip(["lead", "near", "far"], view.changed, strict=True))
    assert changed["lead"] and changed["near"]
    assert not changed["far"]            # 120 m back: its booking still keeps behind
    lead, near = slots.bookings["lead"], slots.bookings["near"]
    assert float(near.profile.t_at(0.0)) >= float(lead.profile.t_at(0.0)) + 1.2 - 1e-6
