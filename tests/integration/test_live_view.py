"""The live view through real processes: ``dsip replay BAG --live`` and ``dsip run --live`` serve the
scene to a WebSocket client that speaks the Foxglove protocol."""

from __future__ import annotations

import re
import signal
import time
from pathlib import Path

import pytest

from dsip_ros.live import server as srv
from dsip_ros.live.client import LiveClient
from tests.bag.util import DSIP, LineWaiter
from tests.live.util import decode, write_scene_bag

pytestmark = pytest.mark.integration

URL = re.compile(r"live view: (ws://\S+)")


def _url(out: LineWaiter, timeout_s: float) -> str:
    assert out.wait_for("live view: ws://", timeout_s), out.join(1)
    return next(m.group(1) for line in out.lines if (m := URL.search(line)))


def _vehicles_frame(client: LiveClient, timeout_s: float):
    """The first vehicles update that holds at least one vehicle."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if client.count(srv.VEHICLES_TOPIC):
            update = decode(client, srv.VEHICLES_TOPIC)
            if update.entities:
                return update
        time.sleep(0.05)
    raise AssertionError(f"no vehicles within {timeout_s} s: {client.received.counts}")


def test_replay_live_serves_the_bag_scene(spawn, tmp_path: Path) -> None:
    bag = write_scene_bag(tmp_path / "bag", steps=120)           # 12 s of simulation time
    player = spawn([*DSIP, "replay", str(bag), "--live", "--live-port", "0"])
    out = LineWaiter(player)
    with LiveClient(_url(out, 90)) as client:
        update = _vehicles_frame(client, 20)
        ids = {e.id for e in update.entities}
        assert ids <= {"vehicle/w1", "vehicle/s1"} and "vehicle/w1" in ids
        assert set(client.topics()) == set(srv.TOPICS)
        assert client.wait_for(srv.STATIC_TOPIC, 1, 10)
        assert {e.id for e in decode(client, srv.STATIC_TOPIC).entities} >= {"lanes", "conflict_zones"}
        assert client.wait_for(srv.TRAJECTORIES_TOPIC, 1, 10)
        assert client.wait_for(srv.STATUS_TOPIC, 1, 10)
        assert "planned" in decode(client, srv.STATUS_TOPIC).message
    assert player.wait(timeout=60) == 0, out.join()
    assert "published" in out.join()


@pytest.mark.slow
def test_run_live_serves_every_vehicle_and_stops_cleanly(spawn, tmp_path: Path) -> None:
    run = spawn([*DSIP, "run", "--controller", "fixed-time", "--sync", "realtime", "--duration", "30",
                 "--live", "--live-port", "0", "--no-progress", "--out", str(tmp_path / "run")])
    out = LineWaiter(run)
    with LiveClient(_url(out, 120)) as client:
        assert client.wait_for(srv.STATIC_TOPIC, 1, 20)
        update = _vehicles_frame(client, 30)
        assert all(e.id.startswith("vehicle/") and e.cubes for e in update.entities)
        n_frames = client.count(srv.VEHICLES_TOPIC)
        time.sleep(2.0)
        # about 10 frames a second (a realtime run steps at 10 Hz)
        assert 8 <= client.count(srv.VEHICLES_TOPIC) - n_frames <= 25
    run.send_signal(signal.SIGINT)                             # Ctrl-C: a clean stop of every child
    assert run.wait(timeout=60) == 130, out.join()
    log = (tmp_path / "run" / "logs" / "live.log")
    assert log.exists(), sorted(p.name for p in (tmp_path / "run" / "logs").iterdir())
    assert "LIVE VIEW DONE frames=" in log.read_text()
