"""``dsip replay BAG``: publish a bag's messages with their recorded timing and QoS.

``--with-planner`` re-plans a bag's traffic offline: on a private loopback domain it starts a fresh
planner process and a recorder, replays the states (and map and clock), then stops both; the new
bag holds the new plans beside the replayed inputs.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import shlex
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from dsip_ros.cli import CliError
from dsip_ros.commands.run import LIVE_MODULE, LIVE_READY_MARKER, add_live_arguments, live_port_from_args

LIVE_START_TIMEOUT_S = 60.0       # the live view builds the conflict zones before it serves
LIVE_MATCH_TIMEOUT_S = 10.0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("replay", help="play a recorded bag (rosbag2 MCAP) back onto ROS 2")
    p.add_argument("bag", type=Path, help="bag directory or .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="play again from the start at the end")
    p.add_argument("--topics", nargs="+", default=[], metavar="T", help="play only these topics")
    p.add_argument("--exclude", nargs="+", default=[], metavar="T", help="do not play these topics")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S", help="start S s into the bag")
    p.add_argument("--clock", nargs="?", type=float, const=40.0, default=0.0, metavar="HZ",
                   help="publish /clock from bag time (default 40 Hz); the recorded /clock is not played")
    p.add_argument("--start-paused", action="store_true", help="start paused (space resumes)")
    p.add_argument("--delay", type=float, default=0.0, metavar="S", help="sleep S s before playing")
    p.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                   help="wait up to S s until every played topic has a subscriber")
    p.add_argument("--with-planner", action="store_true",
                   help="re-plan the bag's states with a fresh planner and record the result")
    p.add_argument("--planner-cmd", default="", metavar="CMD",
                   help="planner command for --with-planner (default: the dsip-planner node)")
    p.add_argument("--output", type=Path, default=None, metavar="DIR",
                   help="bag to write with --with-planner (default: BAG_replanned_<time>)")
    p.add_argument("--settle", type=float, default=2.0, metavar="S",
                   help="with --with-planner, wait S s after the last message before stopping")
    add_live_arguments(p)
    p.set_defaults(func=run)


@contextlib.contextmanager
def _keyboard() -> Iterator:
    """A poll function returning the key pressed (or None); cbreak mode while a TTY is stdin."""
    if not sys.stdin.isatty():
        yield lambda: None
        return
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    tty.setcbreak(fd)

    def poll() -> str | None:
        ready, _, _ = select.select([sys.stdin], [], [], 0)
        return sys.stdin.read(1) if ready else None

    try:
        yield poll
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def _config(args: argparse.Namespace, topics: list[str]):
    from dsip_ros.bag.player import PlaybackConfig

    try:
        return PlaybackConfig(
            rate=args.rate, start_offset_s=args.start_offset, loop=args.loop, start_paused=args.start_paused,
            topics=tuple(topics), exclude=tuple(args.exclude), clock_hz=args.clock or 0.0,
            delay_s=args.delay, wait_for_subscribers_s=args.wait_for_subscribers,
        )
    except ValueError as exc:
        raise CliError(f"{exc}") from exc


@contextlib.contextmanager
def _live_view(args: argparse.Namespace, env: dict[str, str]) -> Iterator[bool]:
    """With ``--live``: the live-view node on the player's domain, from its ready line until the
    block ends; yields whether it runs."""
    from dsip_ros.bag import replan

    port = live_port_from_args(args)
    if port is None:
        yield False
        return
    child_env = {**env, "PYTHONUNBUFFERED": "1"}
    live = None
    try:
        # the player publishes the map only once it plays: the live view subscribes to everything at once
        argv = [sys.executable, "-m", LIVE_MODULE, "--port", str(port), "--map-wait", "0"]
        live = replan.Child("live view", argv, child_env)
        live.wait_for_line(LIVE_READY_MARKER, LIVE_START_TIMEOUT_S)
        ready = [ln for ln in live.lines if ln.startswith(LIVE_READY_MARKER)]
        url = ready[0][len(LIVE_READY_MARKER):].strip() if ready else ""
        print(f"live view: {url} (Foxglove: open connection, layout docs/foxglove-layout.json)",
              file=sys.stderr, flush=True)
        yield True
        live.check_alive()
    except replan.ReplanError as exc:
        raise CliError(str(exc)) from exc
    finally:
        if live is not None:
            live.stop()


def _wait_for_live(node, timeout_s: float) -> None:
    """Until the live view subscribes to the states the player publishes (or ``timeout_s``)."""
    from dsip_ros import topics

    pub = node.publishers_by_topic.get(topics.VEHICLE_STATES)
    deadline = time.monotonic() + timeout_s
    while pub is not None and pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.05)


def _play(args: argparse.Namespace, reader, topics: list[str], required: dict[str, int] | None = None,
          recorded: bool = False, live: bool = False) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from dsip_ros.bag import player_node

    config = _config(args, topics)
    rclpy.init()
    node = None
    try:
        try:
            node = player_node.make_player_node(reader, config)
        except ValueError as exc:
            raise CliError(f"{exc}") from exc
        for topic, reason in node.result.skipped.items():
            print(f"dsip replay: skipping {topic}: {reason}", file=sys.stderr)
        if not node.topics:
            raise CliError(f"nothing to play from {args.bag}: no playable topic selected")
        node.required_subscribers.update(required or {})
        if live:
            _wait_for_live(node, LIVE_MATCH_TIMEOUT_S)
        if recorded:
            if config.wait_for_subscribers_s > 0:
                node.wait_for_subscribers(config.wait_for_subscribers_s)  # the planner is up
            missing = node.wait_until_recorded(30.0)
            if missing:
                print(f"dsip replay: the recorder is not subscribed to {missing}", file=sys.stderr)
        print(f"playing {len(node.topics)} topics from {args.bag} at rate {config.rate:g}"
              + (" (space: pause/resume)" if sys.stdin.isatty() else ""), file=sys.stderr)

        def on_pause(paused: bool) -> None:
            print("[PAUSED]" if paused else "[RUNNING]", file=sys.stderr, flush=True)

        with _keyboard() as poll:
            result = player_node.play(node, reader, config, poll_key=poll, on_pause=on_pause)
        if result.unmatched:
            print(f"dsip replay: no subscriber appeared for {result.unmatched}", file=sys.stderr)
        total = sum(result.published.values())
        print(f"published {total} messages on {len(result.published)} topics", file=sys.stderr)
        if result.skipped:
            print(f"skipped topics: {', '.join(sorted(result.skipped))}", file=sys.stderr)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def run(args: argparse.Namespace) -> int:
    from dsip_ros.bag.errors import BagError
    from dsip_ros.bag.reader import BagReader

    try:
        reader = BagReader(args.bag).open()
    except BagError as exc:
        raise CliError(str(exc)) from exc
    try:
        if not args.with_planner:
            with _live_view(args, dict(os.environ)) as live:
                return _play(args, reader, list(args.topics), live=live)
        return _replan(args, reader)
    finally:
        reader.close()


def _replan(args: argparse.Namespace, reader) -> int:
    from dsip_ros import dds, topics
    from dsip_ros.bag import replan

    try:
        planner_cmd = shlex.split(args.planner_cmd) if args.planner_cmd else replan.default_planner_command()
    except replan.ReplanError as exc:
        raise CliError(str(exc)) from exc
    available = {s.topic.name for s in reader.topics}
    defaults = (topics.VEHICLE_STATES, topics.MAP, topics.CLOCK)
    chosen = list(args.topics) or [t for t in defaults if t in available]
    if topics.VEHICLE_STATES not in chosen:
        raise CliError(f"{args.bag} has no {topics.VEHICLE_STATES} to re-plan (topics: {sorted(available)})")
    output = args.output or args.bag.with_name(f"{args.bag.name}_replanned_{time.strftime('%Y%m%d_%H%M%S')}")
    if output.exists():
        raise CliError(f"{output} already exists: choose another --output")
    with dds.reserved_domain() as domain_id, tempfile.TemporaryDirectory(prefix="dsip_replay_") as tmp:
        env = dds.DdsEnvironment(domain_id=domain_id, profile_path=dds.write_profile(Path(tmp)))
        os.environ.update(env.variables())
        child_env = env.apply()
        child_env["PYTHONUNBUFFERED"] = "1"
        recorder = planner = None
        try:
            recorder = replan.Child("recorder", replan.recorder_command(output), child_env)
            recorder.wait_for_line("RECORDER READY", 30.0)
            planner = replan.Child("planner", planner_cmd, child_env)
            time.sleep(0.5)
            planner.check_alive()
            if not args.wait_for_subscribers:
                args.wait_for_subscribers = 30.0
            with _live_view(args, child_env) as live:
                # the states must reach the recorder, the planner (and the live view) before playing
                code = _play(args, reader, chosen, required={topics.VEHICLE_STATES: 2 + int(live)},
                             recorded=True, live=live)
                time.sleep(max(args.settle, 0.0))
            planner.check_alive()
        except replan.ReplanError as exc:
            raise CliError(str(exc)) from exc
        finally:
            if planner is not None:
                planner.stop()
            if recorder is not None:
                recorder.stop()
        print(f"re-planned bag: {output}", file=sys.stderr)
        return code
