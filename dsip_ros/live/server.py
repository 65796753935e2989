"""The Foxglove WebSocket server of the live view and what it publishes. No rclpy.

``LiveView`` keeps the latest inputs (map, states, plan, planner status) and, on ``tick``, builds
the scene from the newest ones and logs it on the server's channels. It is fed by the live-view
node (``dsip_ros.live.node``) and can be fed directly (tests). Work a channel would only throw
away is skipped: a frame is built only when the states changed and some client subscribes to the
vehicles or trajectories; a plan's lines are built and sent once per plan. The static scene is logged
again whenever a client subscribes to its topic, so a client that connects late still gets it
(the SDK keeps no latched messages); so are the current plan's lines.

Topics (see ``docs/foxglove-layout.json``): ``/live/static`` and ``/live/vehicles`` and
``/live/trajectories`` (foxglove.SceneUpdate), ``/live/planner_status`` (foxglove.Log),
``/live/tf`` (foxglove.FrameTransform, map -> junction).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from dsip_ros.live import scene as sc
from dsip_ros.types import IntersectionMap, Plan, StateSnapshot

STATIC_TOPIC = "/live/static"
VEHICLES_TOPIC = "/live/vehicles"
TRAJECTORIES_TOPIC = "/live/trajectories"
STATUS_TOPIC = "/live/planner_status"
TF_TOPIC = "/live/tf"
TOPICS = (STATIC_TOPIC, VEHICLES_TOPIC, TRAJECTORIES_TOPIC, STATUS_TOPIC, TF_TOPIC)

DEFAULT_PORT = 8765           # Foxglove's default for a WebSocket connection
DEFAULT_RATE_HZ = 10.0
MAX_RATE_HZ = 60.0
TICK_TOLERANCE = 0.1          # of a period
# the Foxglove app and current SDK servers speak this WebSocket subprotocol
SUBPROTOCOL = "foxglove.sdk.v1"


class LiveViewError(RuntimeError):
    """The live view's server cannot start (e.g. its port is taken)."""


@dataclass(frozen=True)
class LiveConfig:
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT         # 0: any free port (printed in the ready line)
    rate_hz: float = DEFAULT_RATE_HZ  # frames per wall-clock second at most
    name: str = "dsip-ros live view"
    scene: sc.SceneSettings = field(default_factory=sc.SceneSettings)

    def __post_init__(self) -> None:
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise ValueError(f"port must be an integer 0..65535, got {self.port!r}")
        if not (math.isfinite(self.rate_hz) and 0 < self.rate_hz <= MAX_RATE_HZ):
            raise ValueError(f"rate_hz must be in (0, {MAX_RATE_HZ:g}], got {self.rate_hz}")
        if not self.host:
            raise ValueError("host must not be empty")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass
class LiveCounters:
    frames: int = 0
    static_scenes: int = 0
    statuses: int = 0
    frames_skipped_no_client: int = 0
    plans_shown: int = 0


class LiveView:
    """The server, its channels and the latest inputs. Thread-safe: inputs may arrive on one
    thread while another ticks."""

    def __init__(self, config: LiveConfig, clock_ns: Callable[[], int] = time.time_ns) -> None:
        import foxglove
        from foxglove.channels import FrameTransformChannel, LogChannel, SceneUpdateChannel
        from foxglove.websocket import ServerListener

        self.config = config
        self.counters = LiveCounters()
        self._clock_ns = clock_ns
        self._lock = threading.Lock()
        self._static: sc.StaticScene | None = None
        self._static_due = threading.Event()
        self._snapshot: StateSnapshot | None = None
        self._snapshot_new = False
        self._plan: Plan | None = None
        self._lines: tuple[sc.TrajectoryLine, ...] = ()
        self._lines_plan_id: int | None = None
        self._lines_sent_plan_id: int | None = None
        self._lines_due = threading.Event()
        self._status: sc.StatusView | None = None
        self._next_tick_ns = 0
        view = self

        class _Listener(ServerListener):
            def on_subscribe(self, client, channel) -> None:
                if channel.topic in (STATIC_TOPIC, TF_TOPIC):
                    view._static_due.set()
                elif channel.topic == TRAJECTORIES_TOPIC:
                    view._lines_due.set()

        try:
            self.server = foxglove.start_server(name=config.name, host=config.host, port=config.port,
                                                server_listener=_Listener())
        except Exception as exc:  # the SDK raises a plain RuntimeError for a taken port
            raise LiveViewError(f"cannot serve the live view on {config.host}:{config.port}: {exc}") from exc
        self.static_channel = SceneUpdateChannel(STATIC_TOPIC)
        self.vehicles_channel = SceneUpdateChannel(VEHICLES_TOPIC)
        self.trajectories_channel = SceneUpdateChannel(TRAJECTORIES_TOPIC)
        self.status_channel = LogChannel(STATUS_TOPIC)
        self.tf_channel = FrameTransformChannel(TF_TOPIC)

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.config.host}:{self.port}"

    # --- inputs ---------------------------------------------------------------------------
    def set_map(self, imap: IntersectionMap) -> None:
        static = sc.static_scene(imap, self.config.scene)
        with self._lock:
            self._static = static
        self._static_due.set()

    def set_snapshot(self, snapshot: StateSnapshot) -> None:
        with self._lock:
            self._snapshot, self._snapshot_new = snapshot, True

    def set_plan(self, plan: Plan) -> None:
        with self._lock:
            self._plan = plan

    def set_status(self, status: sc.StatusView) -> None:
        """Logged at once: a status comes with every plan (2.5 Hz of simulated time), a line each."""
        from dsip_ros.live import foxglove_scene as fs

        self.status_channel.log(fs.status_log(status, self._clock_ns()))
        with self._lock:
            self._status = status
            self.counters.statuses += 1

    # --- output ---------------------------------------------------------------------------
    def due(self, now_ns: int | None = None) -> bool:
        """Whether a tick now would do anything: one period (less ``TICK_TOLERANCE``, so that a
        timer of that period that fires a little early is not skipped) after the last one."""
        now_ns = self._clock_ns() if now_ns is None else now_ns
        return now_ns >= self._next_tick_ns

    def tick(self) -> bool:
        """Log what changed since the last tick; True when a frame was logged. Ticks closer than
        a period (less ``TICK_TOLERANCE``) to the last one return False at once."""
        from dsip_ros.live import foxglove_scene as fs

        now_ns = self._clock_ns()
        if now_ns < self._next_tick_ns:
            return False
        self._next_tick_ns = now_ns + round(self.config.period_s * (1 - TICK_TOLERANCE) * 1e9)
        if self._static_due.is_set():
            with self._lock:
                static = self._static
            if static is not None:
                self._static_due.clear()
                self.static_channel.log(fs.static_update(static, now_ns), log_time=now_ns)
                self.tf_channel.log(fs.junction_transform(static, now_ns), log_time=now_ns)
                self.counters.static_scenes += 1
        with self._lock:
            snapshot, new, plan = self._snapshot, self._snapshot_new, self._plan
            self._snapshot_new = False
        if snapshot is None or not new:
            return False
        want_vehicles = self.vehicles_channel.has_sinks()
        want_lines = self.trajectories_channel.has_sinks()
        if not (want_vehicles or want_lines):
            self.counters.frames_skipped_no_client += 1
            return False
        plan_id = plan.plan_id if plan is not None else None
        if plan_id != self._lines_plan_id:
            self._lines = (sc.trajectory_lines(plan.trajectories, self.config.scene)
                           if plan is not None else ())
            self._lines_plan_id = plan_id
        frame = sc.build_frame(snapshot, plan, self.config.scene, lines=self._lines)
        if want_vehicles:
            self.vehicles_channel.log(fs.vehicles_update(frame, now_ns), log_time=now_ns)
        # the lines change with the plan only: sent once per plan (and again when a client
        # subscribes), not with every frame
        if want_lines and (plan_id != self._lines_sent_plan_id or self._lines_due.is_set()):
            self._lines_due.clear()
            self.trajectories_channel.log(fs.trajectories_update(frame, now_ns), log_time=now_ns)
            self._lines_sent_plan_id = plan_id
            self.counters.plans_shown += 1
        self.counters.frames += 1
        return True

    def close(self) -> None:
        self.server.stop()
