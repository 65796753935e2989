"""The live view's server in this process, seen by a WebSocket client as Foxglove sees it."""

from __future__ import annotations

import socket
import time

import pytest

from dsip_ros.live import scene as sc
from dsip_ros.live import server as srv
from dsip_ros.live.client import LiveClient
from tests.live.util import crossing_map, decode, plan, snapshot


class FakeClock:
    def __init__(self) -> None:
        self.now_ns = 1_000_000_000

    def __call__(self) -> int:
        return self.now_ns

    def advance(self, s: float) -> None:
        self.now_ns += round(s * 1e9)


@pytest.fixture
def clock():
    return FakeClock()


@pytest.fixture
def view(clock):
    v = srv.LiveView(srv.LiveConfig(port=0), clock_ns=clock)
    yield v
    v.close()


def _wait_for_sinks(view: srv.LiveView, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not (view.vehicles_channel.has_sinks() and view.trajectories_channel.has_sinks()):
        assert time.monotonic() < deadline, "the client never subscribed"
        time.sleep(0.02)


def test_a_client_gets_the_channels_the_static_scene_and_frames_with_every_vehicle(view, clock):
    view.set_map(crossing_map())
    with LiveClient(view.url) as client:
        assert client.subprotocol == srv.SUBPROTOCOL
        _wait_for_sinks(view)
        view.set_plan(plan(8, 2))
        view.set_snapshot(snapshot(8))
        assert view.tick()
        assert client.wait_for(srv.VEHICLES_TOPIC) and client.wait_for(srv.TRAJECTORIES_TOPIC)
        assert client.wait_for(srv.STATIC_TOPIC)
        channels = client.topics()
        assert set(channels) == set(srv.TOPICS)
        assert channels[srv.VEHICLES_TOPIC].schema_name == "foxglove.SceneUpdate"
        assert channels[srv.STATUS_TOPIC].schema_name == "foxglove.Log"

        vehicles = decode(client, srv.VEHICLES_TOPIC)
        assert [e.id for e in vehicles.entities] == ["vehicle/w1", "vehicle/s1"]
        assert len(vehicles.deletions) == 1                  # the last frame's vehicles go first
        w1, s1 = vehicles.entities
        meta = {kv.key: kv.value for kv in w1.metadata}
        assert meta == {"driver": sc.DRIVER_PLANNER, "speed_mps": "10.0"}
        assert {kv.key: kv.value for kv in s1.metadata}["driver"] == sc.DRIVER_STOPPED
        cube = w1.cubes[0]
        assert (cube.size.x, cube.size.y) == pytest.approx((5.0, 1.8))
        # the box centre is half a length behind the front bumper (x = -60 + 10 * 0.8 = -52)
        assert (cube.pose.position.x, cube.pose.position.y) == pytest.approx((-54.5, -1.6))
        green = sc.DRIVER_RGBA[sc.DRIVER_PLANNER][:3]
        assert (cube.color.r, cube.color.g, cube.color.b) == pytest.approx(green)

        lines = decode(client, srv.TRAJECTORIES_TOPIC)
        assert sorted(e.id for e in lines.entities) == ["trajectory/s1", "trajectory/w1"]
        w1_line = next(e for e in lines.entities if e.id == "trajectory/w1").lines[0]
        assert len(w1_line.points) == 17                     # 64 points, every 4th and the last

        static = decode(client, srv.STATIC_TOPIC)
        ids = {e.id for e in static.entities}
        assert ids == {"lanes", "junction", "conflict_zones"}
        lanes = next(e for e in static.entities if e.id == "lanes")
        assert len(lanes.lines) == 6

        view.set_status(sc.StatusView(plan_id=2, step=8, time_s=0.8, query_latency_ms=3.0, vehicles_active=2,
                                      vehicles_planned=2, vehicles_excluded=0, conflicts_found=0,
                                      conflicts_resolved=0, cbs_nodes_expanded=1, fallbacks=1,
                                      fallbacks_total=1, budget_exceeded=False))
        assert client.wait_for(srv.STATUS_TOPIC)
        assert "plan 2" in decode(client, srv.STATUS_TOPIC).message


def test_frames_are_throttled_to_the_rate_and_only_sent_for_new_states(view, clock):
    view.set_map(crossing_map())
    with LiveClient(view.url):
        _wait_for_sinks(view)
        view.set_snapshot(snapshot(1))
        assert view.tick()
        view.set_snapshot(snapshot(2))
        clock.advance(0.05)                          # half a period at 10 Hz
        assert not view.due() and not view.tick()
        clock.advance(0.05)
        assert view.due() and view.tick()            # the newest states, now
        clock.advance(0.1)
        assert not view.tick()                       # nothing new since
        assert view.counters.frames == 2


def test_no_frame_is_built_while_no_client_subscribes(view, clock):
    view.set_map(crossing_map())
    view.set_snapshot(snapshot(1))
    assert not view.tick()
    assert view.counters.frames == 0 and view.counters.frames_skipped_no_client == 1


def test_a_client_that_connects_later_still_gets_the_static_scene(view, clock):
    view.set_map(crossing_map())
    view.tick()                                      # logged to nobody
    with LiveClient(view.url) as client:
        _wait_for_sinks(view)
        deadline = time.monotonic() + 10
        while (client.count(srv.STATIC_TOPIC) == 0 or client.count(srv.TF_TOPIC) == 0) \
                and time.monotonic() < deadline:
            clock.advance(0.1)
            view.tick()
            time.sleep(0.02)
        assert client.count(srv.STATIC_TOPIC) >= 1
        assert decode(client, srv.TF_TOPIC).child_frame_id == "junction"


def test_a_taken_port_is_a_live_view_error():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        with pytest.raises(srv.LiveViewError, match=str(port)):
            srv.LiveView(srv.LiveConfig(port=port))


@pytest.mark.parametrize(("kwargs", "field"), [({"port": 70000}, "port"), ({"port": -1}, "port"),
                                               ({"rate_hz": 0.0}, "rate_hz"), ({"rate_hz": 100.0}, "rate_hz"),
                                               ({"host": ""}, "host")])
def test_bad_live_settings_are_refused_with_a_reason(kwargs, field):
    with pytest.raises(ValueError, match=field):
        srv.LiveConfig(**kwargs)


def test_a_plan_s_lines_are_sent_once_per_plan_and_frames_keep_coming(view, clock):
    view.set_map(crossing_map())
    with LiveClient(view.url) as client:
        _wait_for_sinks(view)
        view.set_plan(plan(8, 2))
        for step in (8, 9, 10):                     # three frames under one plan
            view.set_snapshot(snapshot(step))
            assert view.tick()
            clock.advance(0.1)
        view.set_plan(plan(12, 3))
        view.set_snapshot(snapshot(12))
        assert view.tick()
        assert client.wait_for(srv.VEHICLES_TOPIC, 4)
        time.sleep(0.3)
        assert client.count(srv.TRAJECTORIES_TOPIC) == 2 == view.counters.plans_shown
        assert client.count(srv.VEHICLES_TOPIC) == 4
