"""TEST-ONLY planner process: lane-following trajectories for every planning step.

For every states message with ``step % 4 == 0`` it publishes a Plan (``plan.step`` = that step)
whose trajectories continue each vehicle along its lane chain (current lane -> internal lane(s)
-> exit lane of its route) from its current position, at its current speed accelerating at 2.6 m/s^2
(SUMO's default accel) up to the lane speed limit, 3 s ahead at 0.1 s. Vehicles already on the last
edge of their route get no trajectory (their executor falls back to SUMO, which drives them out), so
both executor paths run. ``--malformed`` publishes broken trajectories instead (NaN points, a single
point without heading, a wrong time step, expired validity), to show they are rejected.

This is a test double for the executor path (trajectory -> moveToXY); it plans no conflicts away and
is never used by ``dsip run``. Usage: python fake_planner.py [--malformed] --ros-args -p use_sim_time:=true
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 3)[0])

HORIZON_STEPS = 30
ACCEL_MPS2 = 2.6


class LanePaths:
    """Polyline of a vehicle's lane chain, from the map."""

    def __init__(self, imap) -> None:
        self.by_id = {lane.lane_id: lane for lane in imap.lanes}
        self._cache: dict[tuple[str, str], np.ndarray | None] = {}

    def chain(self, lane_id: str, exit_edge: str) -> list[str] | None:
        chain = [lane_id]
        current = self.by_id.get(lane_id)
        if current is None:
            return None
        for _ in range(8):
            if current.edge_id == exit_edge:
                return chain
            nxt = None
            for cand in current.allowed_next_lanes:
                if self._leads_to(cand, exit_edge, 8):
                    nxt = cand
                    break
            if nxt is None:
                return None
            chain.append(nxt)
            current = self.by_id[nxt]
        return None

    def _leads_to(self, lane_id: str, exit_edge: str, depth: int) -> bool:
        lane = self.by_id.get(lane_id)
        if lane is None or depth == 0:
            return False
        if lane.edge_id == exit_edge:
            return True
        return any(self._leads_to(n, exit_edge, depth - 1) for n in lane.allowed_next_lanes)

    def polyline(self, lane_id: str, exit_edge: str) -> np.ndarray | None:
        key = (lane_id, exit_edge)
        if key not in self._cache:
            chain = self.chain(lane_id, exit_edge)
            if chain is None:
                self._cache[key] = None
            else:
                pts: list[tuple[float, float]] = []
                for lid in chain:
                    for p in self.by_id[lid].centerline_xy_m:
                        if not pts or math.hypot(p[0] - pts[-1][0], p[1] - pts[-1][1]) > 1e-6:
                            pts.append(p)
                self._cache[key] = np.asarray(pts, dtype=float) if len(pts) >= 2 else None
        return self._cache[key]


def follow(poly: np.ndarray, xy: tuple[float, float], distances_m: np.ndarray) -> np.ndarray:
    """Points at ``distances_m`` along ``poly`` from the projection of ``xy`` (clamped at the end)."""
    seg = np.diff(poly, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    p = np.asarray(xy)
    rel = p - poly[:-1]
    t = np.clip(np.einsum("ij,ij->i", rel, seg) / np.maximum(seg_len**2, 1e-12), 0.0, 1.0)
    proj = poly[:-1] + t[:, None] * seg
    d = np.hypot(*(proj - p).T)
    j = int(np.argmin(d))
    s0 = cum[j] + t[j] * seg_len[j]
    s = np.clip(s0 + distances_m, 0.0, cum[-1])
    return np.stack([np.interp(s, cum, poly[:, 0]), np.interp(s, cum, poly[:, 1])], axis=1)


def main() -> None:
    import rclpy
    from dsip_msgs.msg import IntersectionMap, Plan, PlannerStatus, VehicleStateArray
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from rclpy.serialization import serialize_message

    from dsip_ros import conversions, qos, topics
    from dsip_ros import types as t
    from dsip_ros.signing import PlanSigner

    parser = argparse.ArgumentParser()
    parser.add_argument("--malformed", action="store_true")
    argv = sys.argv[1:]
    own = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    opts = parser.parse_args(own)

    class FakePlanner(Node):
        def __init__(self) -> None:
            super().__init__("dsip_fake_planner")
            self.paths: LanePaths | None = None
            self.plan_id = 0
            self.pub = self.create_publisher(Plan, topics.PLAN, qos.PLAN_QOS)
            # signs like the planner when dsip run gives it the key (dsip_ros.signing)
            key_file = self.declare_parameter("signing_key_file", "").value
            self.signer = PlanSigner.from_file(key_file) if key_file else None
            self.status_pub = self.create_publisher(PlannerStatus, topics.PLANNER_STATUS, qos.STATUS_QOS)
            self.create_subscription(IntersectionMap, topics.MAP, self.on_map, qos.MAP_QOS)
            self.create_subscription(VehicleStateArray, topics.VEHICLE_STATES, self.on_states, qos.STATES_QOS)

        def on_map(self, msg) -> None:
            self.paths = LanePaths(conversions.map_from_msg(msg))
            self.speed = {lid: lane.speed_limit_mps for lid, lane in self.paths.by_id.items()}

        def on_states(self, msg) -> None:
            if msg.step % 4 != 0:
                return
            self.plan_id += 1
            now = conversions.time_from_msg(msg.header.stamp)
            dt = float(msg.step_length_s) or 0.1
            times = np.arange(HORIZON_STEPS + 1) * dt
            trajs = []
            for v in msg.vehicles:
                if self.paths is None or not v.route_edges:
                    continue
                if opts.malformed:
                    trajs.append(self.malformed(v, now, dt))
                    continue
                exit_edge = v.route_edges[-1]
                lane = self.paths.by_id.get(v.lane_id)
                if lane is None or lane.edge_id == exit_edge:
                    continue
                poly = self.paths.polyline(v.lane_id, exit_edge)
                if poly is None:
                    continue
                vmax = self.speed.get(v.lane_id, 13.89)
                v0 = min(max(v.speed_mps, 0.0), vmax)
                t_full = (vmax - v0) / ACCEL_MPS2
                tt = np.minimum(times, t_full)
                dist = v0 * tt + 0.5 * ACCEL_MPS2 * tt**2 + vmax * np.maximum(times - t_full, 0.0)
                pts = follow(poly, (v.x_m, v.y_m), dist)
                trajs.append(conversions.trajectory_to_msg(t.Trajectory(
                    vehicle_id=v.id, plan_id=self.plan_id, start_time_s=now, time_step_s=dt, points_xy_m=pts,
                    valid_until_s=now + HORIZON_STEPS * dt, source=t.SOURCE_FALLBACK,
                )))
            plan = Plan(plan_id=self.plan_id, step=msg.step, trajectories=trajs)
            plan.header = msg.header
            if self.signer is not None:
                self.pub.publish(self.signer.sign(serialize_message(plan)))
            else:
                self.pub.publish(plan)
            status = PlannerStatus(plan_id=self.plan_id, step=msg.step, query_latency_ms=1.0,
                                   vehicles_active=len(msg.vehicles), vehicles_planned=len(trajs))
            status.header = msg.header
            self.status_pub.publish(status)

        def malformed(self, v, now: float, dt: float):
            from dsip_msgs.msg import Trajectory, TrajectoryPoint

            kind = self.plan_id % 4
            tr = Trajectory(vehicle_id=v.id, plan_id=self.plan_id)
            tr.start_time = conversions.time_to_msg(now)
            tr.time_step = conversions.duration_to_msg(dt)
            tr.valid_until = conversions.time_to_msg(now + 1.0)
            pts = [TrajectoryPoint(x_m=v.x_m + k, y_m=v.y_m) for k in range(5)]
            if kind == 0:
                pts[2].x_m = math.nan
            elif kind == 1:
                pts = pts[:1]
            elif kind == 2:
                tr.time_step = conversions.duration_to_msg(0.0)
            else:
                pts[1].has_heading = True      # heading on some points only
            tr.points = pts
            return tr

    rclpy.init()
    node = FakePlanner()
    print("FAKE PLANNER READY", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
