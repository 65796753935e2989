"""The query's side of the windows: its vehicles as the bookings see them (``approaches``), what the
bookings give back to the sampler and the walk (``conditionings``, ``stop_lines``, ``walk_keys``),
and where a drawn trajectory occupies the zones (``occupancy``, ``in_windows``).
"""

from __future__ import annotations

import math

import numpy as np

from planner_node.intake.confirmation import VehicleTask
from planner_node.windows import conditioning as cond
from planner_node.windows.booking import Approach, SlotBook, SlotView
from planner_node.windows.zones import ZoneTable

Occupancy = dict[int, tuple[float, float]]     # other movement -> absolute (t_in, t_out) on that zone


def approaches(table: ZoneTable, tasks: list[VehicleTask], leader: np.ndarray) -> list[Approach]:
    """Each task's movement and progress along it (``u``: from the junction entry; past the
    junction, no movement and minus the distance to the entry), with its lane leader."""
    out = []
    for b, task in enumerate(tasks):
        k = table.movement_for(task.lanes)
        xy = np.array([task.state.x_m, task.state.y_m])
        u = -task.along_m if k is None else table.movements[k].progress_m(xy)
        lead = int(leader[b])
        out.append(Approach(task.state.id, -1 if k is None else k, float(u),
                            max(task.state.speed_mps, 0.0),
                            task.speed_limit_mps, task.state.lane_id, lead,
                            tasks[lead].state.length_m if lead >= 0 else 5.0))
    return out


def conditionings(table: ZoneTable, approaches_: list[Approach], view: SlotView,
                  horizon_s: float) -> list[cond.Conditioning]:
    """Each vehicle's window point on its booked (or free) profile, with the curve cap of a turning
    movement slower than the road's limit."""
    out = []
    for b, a in enumerate(approaches_):
        k = a.movement
        curve, v_curve = None, a.v_limit_mps
        if k >= 0 and table.cruise_mps[k] < a.v_limit_mps - 0.1:
            curve, v_curve = (0.0, float(table.movements[k].exit_u_m)), float(table.cruise_mps[k])
        arrival = float(view.order_key_s[b]) if view.booked[b] else math.inf
        out.append(cond.conditioning(view.profiles[b], arrival, horizon_s, a.u_m, curve, v_curve))
    return out


def walk_keys(view: SlotView, tasks: list[VehicleTask], leader: np.ndarray) -> np.ndarray:
    """(n,) the walk's priority keys (CBS's too): the bookings' order, a follower never before the
    vehicle ahead of it on its lane."""
    key = view.order_key_s.copy()
    for _ in range(2):
        for b in np.argsort([task.along_m for task in tasks], kind="stable"):
            lead = leader[b]
            if lead >= 0 and key[b] <= key[lead]:
                key[b] = key[lead] + 1e-3
    return key


def stop_lines(table: ZoneTable, approaches_: list[Approach], view: SlotView, horizon_s: float,
               tolerance_m: float) -> np.ndarray:
    """(n,) arc length to the line each vehicle must not pass in this query: its stop line when its
    first window opens beyond the horizon (down to ``-tolerance_m`` past it), inf for the others."""
    hold = np.full(len(approaches_), np.inf)
    for b, a in enumerate(approaches_):
        if view.booked[b] and view.first_in_s[b] > horizon_s:
            hold[b] = max(table.stop_u_m[a.movement] - a.u_m, -tolerance_m)
    return hold


def occupancy(table: ZoneTable, book: SlotBook, s: np.ndarray, approaches_: list[Approach], view: SlotView,
              now_s: float, horizon_s: float, dt_s: float) -> list[Occupancy | None]:
    """Each booked vehicle's zone occupancy along its trajectory's progress ``s`` (n, T) (other
    movement -> absolute (t_in, t_out)); zones it has left are not in it, nor zones it does not
    reach in the horizon; a zone it is still inside at the horizon's end lasts at least until then."""
    out: list[Occupancy | None] = []
    for b, a in enumerate(approaches_):
        booking = book.bookings.get(a.vehicle_id) if view.booked[b] else None
        if booking is None or not booking.windows:
            out.append(None)
            continue
        js = np.fromiter(booking.windows, dtype=int)
        zin = table.zone_in[a.movement, js] - a.u_m
        zout = table.zone_out[a.movement, js] - a.u_m
        t = cond.first_time_at(s[b:b + 1].repeat(2, axis=0), np.stack([zin, zout]), dt_s)
        occ = {}
        for z, j in enumerate(js):
            if zout[z] <= 0 or not np.isfinite(t[0, z]):
                continue
            t_in = booking.windows[int(j)][0] if zin[z] <= 0 else now_s + t[0, z]
            t_out = (now_s + t[1, z] if np.isfinite(t[1, z])
                     else max(booking.windows[int(j)][1], now_s + horizon_s))
            occ[int(j)] = (float(t_in), float(t_out))
        out.append(occ)
    return out


def in_windows(book: SlotBook, occupancy_: list[Occupancy | None], approaches_: list[Approach],
               margin_s: float) -> np.ndarray:
    """(n,) bool: no trajectory occupies a zone inside another vehicle's window there, within
    ``margin_s`` (the query gives half the booking margin: the walk checks the exact footprints)."""
    return np.array([occ is None or book.occupancy_clear(a.vehicle_id, occ, margin_s)
                     for occ, a in zip(occupancy_, approaches_, strict=True)], dtype=bool)
