"""Per-movement figures from a run's SUMO tripinfo file (pure: no ROS, no SUMO).

Every run writes ``sumo/tripinfo.xml`` (with ``--tripinfo-output.write-unfinished``). The run's
``metrics.json`` averages over all vehicles; grouping the arrived ones by movement (the edge they
entered on and the edge they left on) shows WHERE a controller loses time: grouped this
way, DSIP's right turns at 6 and 8 lanes passed one vehicle per 3.5 s while the signal's
free right turns passed all of their demand.

A movement is ``"<depart edge>-><arrival edge>"``, the edges taken from ``departLane`` and
``arrivalLane`` (a lane id is its edge id, ``_``, its index). Vehicles not arrived by the end
(``arrival`` < 0) are counted per depart edge only: where they were headed is not in the file.

``sumo_waiting_count_mean`` is SUMO's ``waitingCount`` (how often a vehicle fell to 0.1 m/s) averaged
over every vehicle in the file, arrived or not: every vehicle that entered the network (those still
waiting to enter are not in it), the population of ``metrics.json``'s ``stops_per_vehicle``, which
it cross-checks. The two differ by rule: SUMO counts every fall to 0.1 m/s, a vehicle inserted at rest
too, where the run metrics count a stop only after the vehicle was above 1 m/s since its last one
(``sim_bridge.metrics``). A file without ``waitingCount`` gives NaN.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path


class TripinfoError(ValueError):
    """A tripinfo file that cannot be read, with what is wrong and where."""


@dataclass(frozen=True)
class MovementFigures:
    movement: str
    arrived: int
    mean_time_loss_s: float
    mean_depart_delay_s: float
    mean_duration_s: float
    mean_waiting_time_s: float
    mean_waiting_count: float        # SUMO's waitingCount, NaN if the file lacks it


@dataclass(frozen=True)
class TripinfoSummary:
    movements: tuple[MovementFigures, ...]      # sorted by movement
    unfinished_by_depart_edge: dict[str, int]
    vehicles: int = 0                             # every vehicle in the file, arrived or not
    sumo_waiting_count_mean: float = math.nan     # over those (see the module doc)

    def by_movement(self) -> dict[str, MovementFigures]:
        return {m.movement: m for m in self.movements}


def _edge(lane_id: str) -> str:
    edge, sep, index = lane_id.rpartition("_")
    return edge if sep and index.isdigit() else lane_id


def _float(trip: ET.Element, name: str, path: Path) -> float:
    text = trip.get(name)
    try:
        value = float(text) if text is not None else math.nan
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise TripinfoError(f"{path}: tripinfo of vehicle {trip.get('id')!r} has no numeric {name!r} "
                            f"(got {text!r}); is this a SUMO tripinfo file?")
    return value


def _optional_float(trip: ET.Element, name: str, path: Path) -> float:
    """NaN where the attribute is absent; a value that is there must be a number."""
    return math.nan if trip.get(name) is None else _float(trip, name, path)


def summarize_tripinfo(path: Path | str) -> TripinfoSummary:
    """Figures per movement of the arrived vehicles, and the unfinished ones per depart edge."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError as exc:
        raise TripinfoError(f"{path}: no such file (a run writes it as sumo/tripinfo.xml)") from exc
    except ET.ParseError as exc:
        raise TripinfoError(f"{path}: not readable XML ({exc}); a run still in progress has not "
                            f"closed it yet") from exc
    if root.tag != "tripinfos":
        raise TripinfoError(f"{path}: root element is <{root.tag}>, expected <tripinfos>")
    sums: dict[str, list[float]] = {}
    unfinished: dict[str, int] = {}
    vehicles = 0
    waiting_counts = 0.0
    for trip in root.iter("tripinfo"):
        depart_edge = _edge(trip.get("departLane", ""))
        waiting_count = _optional_float(trip, "waitingCount", path)
        vehicles += 1
        waiting_counts += waiting_count
        if _float(trip, "arrival", path) < 0:
            unfinished[depart_edge] = unfinished.get(depart_edge, 0) + 1
            continue
        key = f"{depart_edge}->{_edge(trip.get('arrivalLane', ''))}"
        acc = sums.setdefault(key, [0, 0.0, 0.0, 0.0, 0.0, 0.0])
        acc[0] += 1
        acc[1] += _float(trip, "timeLoss", path)
        acc[2] += _float(trip, "departDelay", path)
        acc[3] += _float(trip, "duration", path)
        acc[4] += _float(trip, "waitingTime", path)
        acc[5] += waiting_count
    movements = tuple(
        MovementFigures(movement=k, arrived=int(a[0]), mean_time_loss_s=a[1] / a[0],
                        mean_depart_delay_s=a[2] / a[0], mean_duration_s=a[3] / a[0],
                        mean_waiting_time_s=a[4] / a[0], mean_waiting_count=a[5] / a[0])
        for k, a in sorted(sums.items()))
    return TripinfoSummary(movements=movements, unfinished_by_depart_edge=dict(sorted(unfinished.items())),
                           vehicles=vehicles,
                           sumo_waiting_count_mean=waiting_counts / vehicles if vehicles else math.nan)
