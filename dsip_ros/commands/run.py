"""``dsip run``: start a whole deployment (bridge, executor hosts, planner, recorder) and supervise it."""

from __future__ import annotations

import argparse
import importlib.util
import json
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from dsip_ros.config import (
    CONTROLLERS,
    DEMAND_READINGS,
    DENSITIES,
    LAYOUTS,
    LEARNED_CONTROLLERS,
    PLANNER_VARIANTS,
    SYNC_MODES,
    RunConfig,
    ScenarioChoice,
    check_demand_scale,
    parse_param_assignment,
)

DEFAULT_DURATION_S = 300.0
RUNS_DIR = Path("runs")
PLANNER_MODULE = "planner_node.node"
RECORDER_MODULE = "dsip_ros.bag.recorder_node"
LIVE_MODULE = "dsip_ros.live.node"
LIVE_READY_MARKER = "LIVE VIEW READY"      # dsip_ros.live.node.READY_MARKER (not imported: it loads rclpy)
DEFAULT_LIVE_PORT = 8765
LOCKSTEP_TIMEOUT_S = 2.0
# a planning query on 2 CPU cores takes up to ~1 s at 4-lane MedD (p99 0.7 s measured): a step that
# waits for the planner gets more room, so that misses stay exceptional and runs stay deterministic
PLANNER_LOCKSTEP_TIMEOUT_S = 10.0


def available(module: str) -> bool:
    """Whether a node module exists (has a ``main``) in this installation."""
    try:
        spec = importlib.util.find_spec(module)
    except ModuleNotFoundError:
        return False
    if spec is None or spec.origin is None:
        return False
    try:
        return "def main(" in Path(spec.origin).read_text()
    except OSError:
        return False


def planner_ready() -> bool:
    """The planner node exists AND its shipped speed-profile prior (planner_node/models/profile_prior.pt)
    is there."""
    if not available(PLANNER_MODULE):
        return False
    spec = importlib.util.find_spec("planner_node")
    if spec is None or not spec.submodule_search_locations:
        return False
    return any((Path(loc) / "models" / "profile_prior.pt").is_file()
               for loc in spec.submodule_search_locations)


def best_controller() -> str:
    """dsip when the planner can run here, else the fixed-time signal baseline."""
    return "dsip" if planner_ready() else "fixed-time"


def add_demand_arguments(p: argparse.ArgumentParser, *, several: bool = False) -> None:
    """``--demand-scale X`` (``several``: ``--demand-scales X [X ...]``) and ``--demand-reading``;
    check the scales with ``demand_scales_from_args`` before anything starts."""
    if several:
        p.add_argument("--demand-scales", "--demand-scale", dest="demand_scales", type=float, nargs="+",
                       default=[1.0], metavar="X",
                       help="multipliers on Table I's density, 0.05..2, one set of rows each; default 1")
    else:
        p.add_argument("--demand-scale", type=float, default=1.0, metavar="X",
                       help="multiplier on Table I's density, 0.05..2; default 1")
    p.add_argument("--demand-reading", choices=DEMAND_READINGS, default=DEMAND_READINGS[0],
                   help="eq. 1's n: the approach's lanes per direction (default) or the movement's own "
                        "lanes (every lane at its Table I rate)")


def demand_scales_from_args(args: argparse.Namespace) -> list[float]:
    """The demand scale(s) the flags ask for, each checked; CliError naming the flag, the value and
    the range for one outside 0.05..2 or not finite."""
    from dsip_ros.cli import CliError

    several = hasattr(args, "demand_scales")
    flag = "--demand-scales" if several else "--demand-scale"
    try:
        return [check_demand_scale(x, flag) for x in (args.demand_scales if several else [args.demand_scale])]
    except ValueError as exc:
        raise CliError(str(exc)) from exc


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--layout", type=int, choices=sorted(LAYOUTS), default=4,
                   help="two-way lanes: 4, 6 or 8 (2, 3, 4 lanes per direction); default 4")
    p.add_argument("--density", choices=DENSITIES, default="MedD", help="demand of Table I; default MedD")
    add_demand_arguments(p)
    p.add_argument("--controller", choices=(*CONTROLLERS, *PLANNER_VARIANTS), default=None,
                   help="default: the best that exists (dsip once the planner exists, else fixed-time); "
                        f"{', '.join(PLANNER_VARIANTS)}: dsip with the variant's planner parameters")
    p.add_argument("--seed", type=int, default=0, help="seed of the departures and of SUMO")
    p.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, metavar="S",
                   help=f"simulated seconds; default {DEFAULT_DURATION_S:.0f}")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory (default runs/<scenario>-<time>)")
    p.add_argument("--sync", choices=SYNC_MODES, default="lockstep",
                   help="lockstep: each step waits for the commands (and plans); realtime: free running "
                        "at --rtf")
    p.add_argument("--record", action="store_true",
                   help="record all topics into DIR/bag (needs dsip-recorder)")
    p.add_argument("--executor-hosts", type=int, default=1, metavar="N",
                   help="executor processes (vehicles split by a hash of their id)")
    p.add_argument("--lockstep-timeout", type=float, default=None, metavar="S",
                   help="wall-clock seconds a step waits for commands/plans; default 2, with the planner "
                        f"(dsip) {PLANNER_LOCKSTEP_TIMEOUT_S:.0f}")
    p.add_argument("--rtf", type=float, default=1.0, help="realtime mode: real-time factor; default 1")
    p.add_argument("--startup-timeout", type=float, default=90.0, metavar="S",
                   help="wall-clock seconds every node has to start")
    p.add_argument("--no-vehicle-nodes", action="store_true",
                   help="executor hosts without one node per vehicle (for measuring their cost)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print metrics.json instead of the table")
    p.add_argument("--planner-param", action="append", default=[], metavar="NAME:=VALUE",
                   help="a dsip-planner ROS parameter (repeatable; the last of a name wins), e.g. "
                        "use_cbs:=false or torch_threads:=2; checked against the planner's settings "
                        "before anything starts")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault (repeatable): plan@executor:drop=0.3, plan@executor:delay=100~50, "
                        "...duplicate=0.1, ...reorder=0.1, kill-planner@T, kill-executor@T[#I]; "
                        "grammar in docs/deployment.md")
    p.add_argument("--keys", type=Path, default=None, metavar="DIR",
                   help="the plan-signing key pair made by `dsip keys DIR` (default: a pair made for the "
                        "run in DIR/keys); plans are signed by the planner and verified by the executors")
    p.add_argument("--no-signing", action="store_true",
                   help="unsigned plans, executed unverified (measuring the cost of signing; not for "
                        "a deployment)")
    add_live_arguments(p)


def add_live_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--live", action="store_true",
                   help="serve the intersection to Foxglove while it runs (ws://127.0.0.1:PORT, "
                        "docs/foxglove-layout.json)")
    p.add_argument("--live-port", type=int, default=DEFAULT_LIVE_PORT, metavar="PORT",
                   help="the live view's WebSocket port (0: any free port, printed at start)")


def live_port_from_args(args: argparse.Namespace) -> int | None:
    """The live view's port when ``--live`` is given, else None; CliError for a port out of range."""
    from dsip_ros.cli import CliError

    if not args.live:
        return None
    if not 0 <= args.live_port <= 65535:
        raise CliError(f"--live-port must be 0..65535, got {args.live_port}")
    return args.live_port


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("run", help="run one scenario as a ROS 2 deployment")
    add_run_arguments(p)
    p.set_defaults(func=run)


def config_from_args(args: argparse.Namespace) -> RunConfig:
    from dsip_ros.cli import CliError

    (demand_scale,) = demand_scales_from_args(args)
    controller = args.controller or best_controller()
    variant_params: tuple[str, ...] = ()
    if controller in PLANNER_VARIANTS:
        variant_params, controller = PLANNER_VARIANTS[controller], "dsip"
    from dsip_ros.faults import FaultSpecError, parse_faults

    try:
        faults = parse_faults(getattr(args, "fault", []), args.seed)
    except FaultSpecError as exc:
        raise CliError(str(exc)) from exc
    if getattr(args, "keys", None) is not None and getattr(args, "no_signing", False):
        raise CliError("--keys and --no-signing exclude each other")
    try:
        scenario = ScenarioChoice(layout=args.layout, density=args.density, controller=controller,
                                  seed=args.seed, duration_s=float(args.duration),
                                  demand_scale=demand_scale, demand_reading=args.demand_reading)
        out = args.out or RUNS_DIR / f"{scenario.label()}-{time.strftime('%Y%m%d-%H%M%S')}"
        cfg = RunConfig(
            scenario=scenario, out_dir=out.resolve(), sync=args.sync, record=args.record,
            executor_hosts=args.executor_hosts,
            lockstep_timeout_s=args.lockstep_timeout if args.lockstep_timeout is not None else (
                PLANNER_LOCKSTEP_TIMEOUT_S if scenario.planner_driven else LOCKSTEP_TIMEOUT_S),
            realtime_factor=args.rtf, startup_timeout_s=args.startup_timeout,
            vehicle_nodes=not args.no_vehicle_nodes, progress=not args.no_progress,
            planner_params=planner_params_from([*variant_params, *args.planner_param]),
            live_port=live_port_from_args(args),
            sign_plans=not getattr(args, "no_signing", False),
            keys_dir=getattr(args, "keys", None),
            faults=faults,
        )
    except ValueError as exc:
        raise CliError(f"bad run settings: {exc}") from exc
    check_planner_params(tuple(cfg.planner_param_values().items()))
    return cfg


def planner_params_from(items: list[str]) -> tuple[tuple[str, object], ...]:
    """``NAME:=VALUE`` strings to (name, typed value) pairs in order, the last of a name kept
    (as ``--ros-args -p`` does). Raises ValueError for a string not of that form."""
    values: dict[str, object] = {}
    for item in items:
        name, value = parse_param_assignment(item)
        values.pop(name, None)
        values[name] = value
    return tuple(values.items())


def check_planner_params(pairs: tuple[tuple[str, object], ...]) -> None:
    """Raise CliError unless the planner accepts these parameters (names, types, values): the
    check the planner node makes at start-up, made before any process starts."""
    from dsip_ros.cli import CliError

    if not pairs:
        return
    from planner_node.config import PlannerConfig

    try:
        PlannerConfig.from_params(dict(pairs))
    except ValueError as exc:
        raise CliError(f"bad --planner-param: {exc}") from exc


def check_components(cfg: RunConfig) -> None:
    from dsip_ros.cli import CliError

    if cfg.scenario.planner_driven and not available(PLANNER_MODULE):
        raise CliError(
            "--controller dsip needs the roadside planner node (planner_node/node.py, `dsip-planner`), "
            "which is not part of this installation yet; use --controller fixed-time or sumo-unregulated"
        )
    if cfg.scenario.planner_driven and not planner_ready():
        raise CliError(
            "--controller dsip needs the planner's trained speed-profile prior "
            "planner_node/models/profile_prior.pt, "
            "which is missing: train it with `dsip train` (or use --controller fixed-time)"
        )
    if cfg.scenario.controller in LEARNED_CONTROLLERS:
        check_learned_checkpoint(cfg.scenario.controller, cfg.scenario.layout)
    if cfg.record and not available(RECORDER_MODULE):
        raise CliError(
            "--record needs the recorder node (dsip_ros/bag/recorder_node.py, `dsip-recorder`), which is "
            "not part of this installation yet; run without --record"
        )
    if cfg.live_port is not None and importlib.util.find_spec("foxglove") is None:
        raise CliError("--live needs the Foxglove SDK (the foxglove-sdk package): run `make setup` again")


def check_learned_checkpoint(name: str, layout: int) -> None:
    """CliError unless the shipped checkpoint of learned controller ``name`` serves ``layout``
    (the message names the file and the command that rebuilds it)."""
    from dsip_ros.cli import CliError
    from sim_bridge.signals.learned.checkpoint import (
        CheckpointError,
        default_checkpoint_path,
        read_checkpoint,
    )

    try:
        read_checkpoint(default_checkpoint_path(name, layout), name, layout)
    except CheckpointError as exc:
        raise CliError(f"--controller {name}: {exc}") from exc


@dataclass
class RunResult:
    metrics: dict
    out_dir: Path
    peak_rss_mb: float


def run(args: argparse.Namespace) -> int:
    from dsip_ros.progress import summary_table

    cfg = config_from_args(args)
    check_components(cfg)
    result = launch(cfg)
    if args.json:
        print(json.dumps(result.metrics, indent=2, sort_keys=True))
    else:
        print(summary_table(result.metrics))
        print(f"outputs: {result.out_dir}/metrics.json, timeseries.csv, logs/")
    return 0


def _child_specs(cfg: RunConfig, python: str, planner_argv: tuple[str, ...] | None = None):
    from dsip_ros import __version__
    from dsip_ros.config import bridge_param_values, ros_param_args
    from dsip_ros.launcher import ChildSpec

    sim_time = ["--ros-args", "-p", "use_sim_time:=true"]
    bridge = ChildSpec("bridge", (python, "-m", "sim_bridge.node",
                                  *ros_param_args(bridge_param_values(cfg.bridge_config()))),
                       ready_marker="BRIDGE MAP PUBLISHED")
    hosts = []
    for i in range(cfg.executor_hosts):
        h = cfg.host_config(i)
        argv = [python, "-m", "vehicle_agents.host", "--host-index", str(i), "--num-hosts", str(h.num_hosts),
                "--controller", h.controller, "--sync", h.sync, "--plan-wait-s", repr(h.plan_wait_s),
                "--stats-file", str(cfg.out_dir / f"executor_host_{i}.json")]
        if not h.vehicle_nodes:
            argv.append("--no-vehicle-nodes")
        if cfg.record:   # the recorder reads the commands too: match it before the first answer
            argv += ["--command-subscribers", "2"]
        if h.verify_key_file:
            argv += ["--verify-key", h.verify_key_file]
        elif h.allow_unsigned:
            argv.append("--allow-unsigned")
        for spec in h.faults:
            argv += ["--fault", spec]
        hosts.append(ChildSpec(f"executor_host_{i}", (*argv, *sim_time), ready_marker="HOST READY"))
    planner = None
    if cfg.scenario.planner_driven:
        argv = planner_argv or (python, "-m", PLANNER_MODULE)
        signing = {}
        if cfg.keys_path is not None:
            from dsip_ros.signing import PRIVATE_KEY_FILE

            signing = {"signing_key_file": str(cfg.keys_path / PRIVATE_KEY_FILE)}
        params = ros_param_args({"out_dir": str(cfg.out_dir), **signing, **cfg.planner_param_values()})[1:]
        planner = ChildSpec("planner", (*argv, *sim_time, *params))
    recorder = None
    if cfg.record:
        s = cfg.scenario
        custom = [f"scenario={s.label()}", f"layout={s.layout}", f"density={s.density}",
                  f"demand_scale={s.demand_scale!r}", f"demand_reading={s.demand_reading}",
                  f"controller={s.controller}", f"seed={s.seed}", f"duration_s={s.duration_s}",
                  f"sync={cfg.sync}", f"executor_hosts={cfg.executor_hosts}",
                  f"planner={'planner_node' if s.planner_driven else 'none'}", f"version={__version__}",
                  f"plan_signing={'on' if cfg.keys_path is not None else 'off'}",
                  f"faults={';'.join(f.spec() for f in cfg.faults) or 'none'}"]
        # log times on the simulation clock, like every other node of the run
        argv = (python, "-m", RECORDER_MODULE, "--output", str(cfg.out_dir / "bag"), "--use-sim-time",
                "--custom", *custom)
        recorder = ChildSpec("recorder", argv, ready_marker="RECORDER READY")
    live = None
    if cfg.live_port is not None:
        live = ChildSpec("live", (python, "-m", LIVE_MODULE, "--port", str(cfg.live_port)),
                         ready_marker=LIVE_READY_MARKER)
    return bridge, hosts, planner, recorder, live


def write_run_config(cfg: RunConfig) -> dict:
    """``DIR/run_config.json``: the run's settings (the scenario's demand scale and reading among
    them), the commit it runs from (``source_revision``) and its ``provenance`` (commit, dirty
    tree, Python and key package versions, machine)."""
    from dsip_ros.provenance import provenance

    prov = provenance()
    run_config = {**cfg.to_json_dict(), "source_revision": prov["source_revision"], "provenance": prov}
    (cfg.out_dir / "run_config.json").write_text(json.dumps(run_config, indent=2) + "\n")
    return run_config


def launch(cfg: RunConfig, *, planner_argv: tuple[str, ...] | None = None) -> RunResult:
    """Run one deployment to completion; raises CliError naming the child that failed.

    ``planner_argv`` replaces the planner's command line (integration tests start a test double
    this way; `dsip run` never passes it).
    """
    from dsip_ros import dds
    from dsip_ros.cli import CliError
    from dsip_ros.launcher import LaunchError, Supervisor
    from dsip_ros.progress import parse_progress, render_bar

    cfg.out_dir.mkdir(parents=True, exist_ok=True)
    _RSS_SAMPLES.clear()
    # never report a previous run
    for stale in ("metrics.json", "timeseries.csv", "planner.json", "planner_queries.csv"):
        (cfg.out_dir / stale).unlink(missing_ok=True)
    for stale_host in cfg.out_dir.glob("executor_host_*.json"):
        stale_host.unlink()
    write_run_config(cfg)
    prepare_keys(cfg)
    show = cfg.progress and sys.stderr.isatty()
    last_print = [0.0]
    sim_time_s = [0.0]            # the bridge's latest reported simulation time (kill faults)
    first_plans: list[str] = []   # each planner start's "PLANNER FIRST PLAN ..." line

    def on_line(name: str, line: str) -> None:
        if name == "live" and line.startswith(LIVE_READY_MARKER):
            url = line[len(LIVE_READY_MARKER):].strip()
            print(f"live view: {url} (Foxglove: open connection, layout docs/foxglove-layout.json)",
                  file=sys.stderr, flush=True)
            return
        if name == "planner" and line.startswith("PLANNER FIRST PLAN"):
            first_plans.append(line)
        if name != "bridge":
            return
        p = parse_progress(line)
        if p is None:
            return
        sim_time_s[0] = p.time_s
        if show:
            sys.stderr.write("\r" + render_bar(p))
            sys.stderr.flush()
        elif cfg.progress and time.monotonic() - last_print[0] > 10.0:
            last_print[0] = time.monotonic()
            print(render_bar(p), file=sys.stderr, flush=True)

    previous_term = signal.getsignal(signal.SIGTERM)

    def on_term(signum, frame):  # SIGTERM stops the run like Ctrl-C
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    peak_rss = 0.0
    sup = None
    kills: list[dict] = []
    try:
        with dds.reserved_domain() as domain_id:
            profile = dds.write_profile(cfg.out_dir / "dds")
            env = dds.DdsEnvironment(domain_id=domain_id, profile_path=profile).apply()
            env["PYTHONUNBUFFERED"] = "1"
            sup = Supervisor(env, log_dir=cfg.out_dir / "logs", on_line=on_line)
            specs = _child_specs(cfg, sys.executable, planner_argv)
            bridge_spec, host_specs, planner_spec, recorder_spec, live_spec = specs
            try:
                started = []
                if recorder_spec is not None:
                    rec = sup.start(recorder_spec)
                    sup.wait_ready([rec], cfg.startup_timeout_s)
                # bridge first: its publishers (the transient-local map included) exist before any
                # subscriber, so a recorder subscribes with the publishers' QoS
                bridge = sup.start(bridge_spec)
                sup.wait_ready([bridge], cfg.startup_timeout_s)
                started += [sup.start(h) for h in host_specs]
                if live_spec is not None:      # a subscriber the bridge waits for, like the hosts
                    started.append(sup.start(live_spec))
                if planner_spec is not None:
                    sup.start(planner_spec)
                sup.wait_ready(started, cfg.startup_timeout_s)
                code = _watch(sup, bridge, cfg.kill_faults, sim_time_s, kills)
                peak_rss = max(peak_rss, _rss_mb(sup))
                if show:
                    sys.stderr.write("\n")
                if code != 0:
                    raise bridge.failure("failed")
                order = [*[c for c in sup.children if c.name.startswith("executor_host") or c.name == "live"]]
                order += [c for c in sup.children if c.name == "planner"]   # the restarted one too
                sup.stop_all(order=order)
            except LaunchError as exc:
                raise CliError(f"the run stopped: {exc}") from exc
            finally:
                peak_rss = max(peak_rss, _rss_mb(sup))
                _stop_everything(sup)
    except KeyboardInterrupt:
        if sup is not None:
            _stop_everything(sup)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous_term)
        dds.clean_shm_leftovers()
    metrics = _read_metrics(cfg.out_dir)
    if not metrics:
        raise CliError(
            f"the bridge finished but wrote no {cfg.out_dir}/metrics.json (see {cfg.out_dir}/logs)"
        )
    metrics["peak_rss_mb_all_children"] = peak_rss
    executors = executor_totals(sorted(cfg.out_dir.glob("executor_host_*.json")))
    if executors is not None:
        metrics["executors"] = executors
    planner_json = cfg.out_dir / "planner.json"
    if planner_json.exists():
        try:
            metrics["planner"] = json.loads(planner_json.read_text())
        except ValueError:
            metrics["planner"] = {"error": "planner.json is not valid JSON"}
    metrics["plan_signing"] = cfg.keys_path is not None
    if cfg.faults:
        metrics["faults"] = {"specs": [f.spec() for f in cfg.faults], "kills": kills,
                             "planner_first_plans": [_first_plan_fields(line) for line in first_plans]}
    (cfg.out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    return RunResult(metrics=metrics, out_dir=cfg.out_dir, peak_rss_mb=peak_rss)


_RSS_SAMPLES: dict[int, float] = {}


def prepare_keys(cfg: RunConfig) -> None:
    """The run's plan-signing keys: ``--keys DIR`` checked, or a pair made in ``out_dir/keys``
    (kept when a run in the same folder made one before)."""
    from dsip_ros.cli import CliError
    from dsip_ros.signing import (
        PRIVATE_KEY_FILE,
        PUBLIC_KEY_FILE,
        KeyFileError,
        generate_key_pair,
        load_private_key,
        load_public_key,
    )

    keys = cfg.keys_path
    if keys is None or not cfg.scenario.planner_driven:
        return
    private, public = keys / PRIVATE_KEY_FILE, keys / PUBLIC_KEY_FILE
    try:
        if cfg.keys_dir is None and not (private.exists() and public.exists()):
            generate_key_pair(keys)
        load_private_key(private)
        load_public_key(public)
    except KeyFileError as exc:
        raise CliError(f"plan signing: {exc} (make a pair with `dsip keys DIR`)") from exc


def _first_plan_fields(line: str) -> dict:
    """``PLANNER FIRST PLAN step=S plan_id=I after_first_states_ms=X signed=B`` -> a dict."""
    out: dict = {}
    for word in line.split()[3:]:
        key, _, value = word.partition("=")
        if value in ("True", "False"):
            out[key] = value == "True"
            continue
        try:
            out[key] = float(value) if "." in value else int(value)
        except ValueError:
            out[key] = value
    return out


def _watch(sup, bridge, kill_faults=(), sim_time_s=(0.0,), kills: list | None = None) -> int:
    """Wait for the bridge to finish, sampling children's memory; any other death is an error.

    A kill fault whose time the bridge has reported is carried out here: the named child is
    SIGKILLed and started again (``Supervisor.restart``), and the event appended to ``kills``."""
    pending = sorted(kill_faults, key=lambda f: f.at_s)
    while True:
        code = bridge.poll()
        if code is not None:
            bridge.finish_reading()
            return code
        while pending and sim_time_s[0] >= pending[0].at_s:
            fault = pending.pop(0)
            child = next((c for c in sup.children if c.name == fault.child_name), None)
            if child is None:
                continue
            t0 = time.monotonic()
            sup.restart(child)
            if kills is not None:
                kills.append({"spec": fault.spec(), "child": fault.child_name,
                              "killed_at_sim_s": sim_time_s[0],
                              "restart_wall_s": round(time.monotonic() - t0, 3)})
            print(f"dsip: fault {fault.spec()}: {fault.child_name} killed at simulated "
                  f"{sim_time_s[0]:.1f} s and restarted", file=sys.stderr, flush=True)
        sup.check_alive(except_=bridge)
        _rss_mb(sup)
        time.sleep(0.2)


def _rss_mb(sup) -> float:
    """Current RSS sum of all live children (MiB); also keeps the peak seen per child."""
    if sup is None:
        return 0.0
    total = 0.0
    for child in sup.children:
        try:
            with open(f"/proc/{child.pid}/status") as fh:
                for line in fh:
                    if line.startswith("VmHWM:"):
                        _RSS_SAMPLES[child.pid] = max(_RSS_SAMPLES.get(child.pid, 0.0),
                                                      float(line.split()[1]) / 1024)
        except OSError:
            pass
        total += _RSS_SAMPLES.get(child.pid, 0.0)
    return total


def _stop_everything(sup) -> None:
    """Bridge first (it writes metrics on SIGINT), then hosts/planner, recorder last."""
    if sup is None:
        return
    first = [c for c in sup.children if c.name == "bridge"]
    middle = [c for c in sup.children if c.name not in ("bridge", "recorder")]
    last = [c for c in sup.children if c.name == "recorder"]
    sup.stop_all(order=[*first, *middle, *last])


EXECUTOR_COUNTERS = ("steps_answered", "commands", "trajectory_commands", "plans_received",
                     "trajectories_rejected", "trajectories_withdrawn", "late_switches", "late_plans_refused",
                     "plan_waits_timed_out", "steps_skipped", "bad_messages", "plans_verified")
# counters by reason, added up over the hosts
EXECUTOR_REASON_COUNTERS = ("fallbacks", "plan_rejections")
DEGRADATION_SUMS = ("degraded_steps", "vehicles_degraded", "vehicles_mrm")


def executor_totals(paths: list[Path]) -> dict | None:
    """The executor hosts' counters (``executor_host_N.json``) added up, with their fallbacks by
    reason, as ``metrics.json``'s ``executors``; None without any such file. A file that cannot
    be read is named in ``unreadable`` (its counters are then missing from the sums)."""
    if not paths:
        return None
    out: dict = {"hosts": len(paths), **{key: 0 for key in EXECUTOR_COUNTERS},
                 **{key: {} for key in EXECUTOR_REASON_COUNTERS},
                 "degradation": {**{key: 0 for key in DEGRADATION_SUMS}, "commands": {}, "vehicles": {}},
                 "plan_link_faults": [], "unreadable": []}
    for path in paths:
        try:
            host = json.loads(path.read_text())
            counts = {key: int(host.get(key, 0)) for key in EXECUTOR_COUNTERS}
            by_reason = {key: {str(k): int(v) for k, v in dict(host.get(key, {})).items()}
                         for key in EXECUTOR_REASON_COUNTERS}
            degradation = dict(host.get("degradation") or {})
            deg_sums = {key: int(degradation.get(key, 0)) for key in DEGRADATION_SUMS}
            deg_reasons = {key: {str(k): int(v) for k, v in dict(degradation.get(key, {})).items()}
                           for key in ("commands", "vehicles")}
            link = host.get("plan_link_fault")
        except (OSError, ValueError, TypeError, AttributeError):
            out["unreadable"].append(path.name)
            continue
        for key, value in counts.items():
            out[key] += value
        for key, reasons in by_reason.items():
            for reason, value in reasons.items():
                out[key][reason] = out[key].get(reason, 0) + value
        for key, value in deg_sums.items():
            out["degradation"][key] += value
        for key, reasons in deg_reasons.items():
            for reason, value in reasons.items():
                out["degradation"][key][reason] = out["degradation"][key].get(reason, 0) + value
        if link:
            out["plan_link_faults"].append({"host": path.stem, **link})
    for key in EXECUTOR_REASON_COUNTERS:
        out[key] = dict(sorted(out[key].items()))
    return out


def _read_metrics(out_dir: Path) -> dict:
    path = out_dir / "metrics.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
