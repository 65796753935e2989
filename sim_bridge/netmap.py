"""SUMO network -> ``dsip_ros.types.IntersectionMap`` (every lane, internal ones included).

Read straight from the ``.net.xml`` (the file libsumo loads, so shapes are identical to what
``lane.getShape`` reports). ``allowed_next_lanes`` follows SUMO connections: a normal lane points
to the internal "via" lane of each connection, an internal lane to the next internal lane or to the
exit lane, so a route's lane chain can be followed lane by lane.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path

from dsip_ros.types import IntersectionMap, LaneShape
from sim_bridge.errors import NetMapError

SUMO_DEFAULT_LANE_WIDTH_M = 3.2


def _parse_shape(text: str, lane_id: str) -> tuple[tuple[float, float], ...]:
    try:
        pts = tuple((float(x), float(y)) for x, y, *_ in (p.split(",") for p in text.split()))
    except ValueError as exc:
        raise NetMapError(f"lane {lane_id!r} has an unreadable shape {text!r}") from exc
    if len(pts) < 2 or not all(math.isfinite(c) for p in pts for c in p):
        raise NetMapError(f"lane {lane_id!r} shape needs >= 2 finite points, got {text!r}")
    return pts


def load_intersection_map(net_file: Path | str, network_id: str | None = None,
                          junction_id: str = "C") -> IntersectionMap:
    net_file = Path(net_file)
    try:
        root = ET.parse(net_file).getroot()
    except (OSError, ET.ParseError) as exc:
        raise NetMapError(f"cannot read SUMO network {net_file}: {exc}") from exc

    next_lanes: dict[str, list[str]] = defaultdict(list)
    for c in root.iter("connection"):
        frm, to = c.get("from"), c.get("to")
        if frm is None or to is None or c.get("fromLane") is None:
            continue
        src = f"{frm}_{c.get('fromLane')}"
        nxt = c.get("via") or f"{to}_{c.get('toLane')}"
        if nxt not in next_lanes[src]:
            next_lanes[src].append(nxt)

    lanes: list[LaneShape] = []
    edges: list[tuple[str, tuple[str, ...]]] = []
    for e in root.iter("edge"):
        eid = e.get("id", "")
        function = e.get("function", "normal")
        if function not in ("normal", "internal"):
            continue  # crossings/walkingareas do not exist in these networks
        edge_lanes = []
        for ln in e.iter("lane"):
            lid = ln.get("id", "")
            edge_lanes.append(LaneShape(
                lane_id=lid, edge_id=eid, index=int(ln.get("index", "0")),
                width_m=float(ln.get("width", SUMO_DEFAULT_LANE_WIDTH_M)),
                speed_limit_mps=float(ln.get("speed", "nan")),
                centerline_xy_m=_parse_shape(ln.get("shape", ""), lid),
                allowed_next_lanes=tuple(next_lanes.get(lid, ())),
            ))
        edge_lanes.sort(key=lambda lane: lane.index)
        lanes.extend(edge_lanes)
        edges.append((eid, tuple(lane.lane_id for lane in edge_lanes)))
    if not lanes:
        raise NetMapError(f"{net_file} contains no lanes")

    xs = [p[0] for lane in lanes for p in lane.centerline_xy_m]
    ys = [p[1] for lane in lanes for p in lane.centerline_xy_m]
    half_width = max(lane.width_m for lane in lanes) / 2.0
    bounds = (min(xs) - half_width, min(ys) - half_width, max(xs) + half_width, max(ys) + half_width)

    conflict: tuple[tuple[float, float], ...] = ()
    for j in root.iter("junction"):
        if j.get("id") == junction_id and j.get("shape"):
            conflict = _parse_shape(j.get("shape", ""), f"junction {junction_id}")
    if network_id is None:
        network_id = net_file.parent.name or net_file.stem
    return IntersectionMap(network_id=network_id, lanes=tuple(lanes), edges=tuple(edges),
                           bounds_m=bounds, conflict_area_xy_m=conflict)


def is_internal(lane_id: str) -> bool:
    return lane_id.startswith(":")


def movement_lane_chains(imap: IntersectionMap) -> list[tuple[str, ...]]:
    """Every lane-level movement through the junction: (entry lane, internal lane(s)..., exit lane).

    Sorted, so the list is stable between runs.
    """
    by_id = {lane.lane_id: lane for lane in imap.lanes}
    chains: list[tuple[str, ...]] = []
    for lane in imap.lanes:
        if is_internal(lane.lane_id):
            continue
        for first in lane.allowed_next_lanes:
            if not is_internal(first):
                continue
            chain = [lane.lane_id, first]
            current = by_id[first]
            while is_internal(current.lane_id):
                if len(current.allowed_next_lanes) != 1:
                    count = len(current.allowed_next_lanes)
                    raise NetMapError(
                        f"internal lane {current.lane_id!r} has {count} successors, expected exactly 1"
                    )
                nxt = current.allowed_next_lanes[0]
                if nxt not in by_id:
                    raise NetMapError(f"lane {current.lane_id!r} leads to unknown lane {nxt!r}")
                chain.append(nxt)
                current = by_id[nxt]
                if len(chain) > 16:
                    raise NetMapError(f"lane chain from {lane.lane_id!r} does not leave the junction")
            chains.append(tuple(chain))
    return sorted(chains)


def chain_polyline(imap: IntersectionMap, chain: tuple[str, ...]) -> tuple[tuple[float, float], ...]:
    """Concatenated centerline of a lane chain, consecutive duplicate points removed."""
    pts: list[tuple[float, float]] = []
    for lane_id in chain:
        for p in imap.lane(lane_id).centerline_xy_m:
            if not pts or math.hypot(p[0] - pts[-1][0], p[1] - pts[-1][1]) > 1e-6:
                pts.append(p)
    return tuple(pts)


def movements(imap: IntersectionMap) -> dict[tuple[str, str], list[tuple[str, ...]]]:
    """(entry edge, exit edge) -> its lane chains."""
    by_id = {lane.lane_id: lane for lane in imap.lanes}
    out: dict[tuple[str, str], list[tuple[str, ...]]] = defaultdict(list)
    for chain in movement_lane_chains(imap):
        out[(by_id[chain[0]].edge_id, by_id[chain[-1]].edge_id)].append(chain)
    return dict(out)
