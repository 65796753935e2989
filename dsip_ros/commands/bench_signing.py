"""``dsip bench signing``: what signing and verifying plans add to a DSIP run's wall time.

Runs the same scenario (4-lane MedD by default, seed 0, the planner's CBS bounded by expansions
only, so both runs do the same planning work) with plans unsigned (``--no-signing``) and signed,
alternating the order in each repeat so that a trend in the machine's load falls on both alike.
The figure is the median over repeats of the signed / unsigned wall-time ratio of the bridge's
stepping loop; beside it each run's CPU time and the per-plan cost of signing and verifying a plan
of the run's size, measured in this process.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

TARGET_RATIO = 1.05


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    p = bench_subparsers.add_parser("signing", help="wall-time cost of signed plans (signed / unsigned runs)")
    p.add_argument("--duration", type=float, default=60.0, metavar="S", help="simulated s per run")
    p.add_argument("--repeats", type=int, default=3,
                   help="signed and unsigned runs each; the median ratio is reported")
    p.add_argument("--layout", type=int, choices=(4, 6, 8), default=4, help="two-way lanes of the scenario")
    p.add_argument("--density", default="MedD", choices=("MinD", "LowD", "MedD", "HigD", "MaxD"),
                   help="Table I density")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep run outputs under DIR")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def per_plan_cost_ms(trajectories: int, points: int = 64, rounds: int = 50) -> dict[str, float]:
    """Median ms to sign and to verify one plan of ``trajectories`` x ``points`` (this process)."""
    import numpy as np
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    from dsip_ros import types as t
    from dsip_ros import wire
    from dsip_ros.signing import PlanSigner, PlanVerifier

    key = Ed25519PrivateKey.generate()
    signer, verifier = PlanSigner(key), PlanVerifier(key.public_key())
    trajs = tuple(t.Trajectory(vehicle_id=f"veh{i}", plan_id=1, start_time_s=0.0, time_step_s=0.1,
                               points_xy_m=np.random.default_rng(i).random((points, 2)) * 100,
                               valid_until_s=6.4) for i in range(trajectories))
    sign_ms, verify_ms = [], []
    for r in range(rounds):
        data = wire.encode_plan(t.Plan(plan_id=r + 1, step=4 * (r + 1), time_s=0.4 * (r + 1),
                                       trajectories=trajs))
        t0 = time.perf_counter()
        signed = signer.sign(data)
        t1 = time.perf_counter()
        if verifier.check(signed, None) is not None:
            raise RuntimeError("a freshly signed plan did not verify")
        t2 = time.perf_counter()
        sign_ms.append((t1 - t0) * 1e3)
        verify_ms.append((t2 - t1) * 1e3)
    return {"trajectories": trajectories, "bytes": len(data) + 64,
            "sign_ms": statistics.median(sign_ms), "verify_ms": statistics.median(verify_ms)}


def _children_cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(args: argparse.Namespace) -> int:
    from dsip_ros.cli import CliError
    from dsip_ros.commands.run import check_components, launch
    from dsip_ros.config import RunConfig, ScenarioChoice

    if args.repeats < 1:
        raise CliError(f"--repeats must be >= 1, got {args.repeats}")
    root = args.keep or Path(tempfile.mkdtemp(prefix="dsip-bench-signing-"))
    rows = []
    for rep in range(args.repeats):
        order = (False, True) if rep % 2 == 0 else (True, False)
        pair = {}
        for signed in order:
            try:
                cfg = RunConfig(
                    scenario=ScenarioChoice(layout=args.layout, density=args.density, controller="dsip",
                                            seed=0, duration_s=args.duration),
                    out_dir=(root / f"rep{rep}-{'signed' if signed else 'unsigned'}").resolve(),
                    progress=False, lockstep_timeout_s=10.0, sign_plans=signed,
                    planner_params=(("cbs_deterministic", True),),
                )
            except ValueError as exc:
                raise CliError(f"bad benchmark setting: {exc}") from exc
            check_components(cfg)
            cpu0 = _children_cpu_s()
            m = launch(cfg).metrics
            host = json.loads((cfg.out_dir / "executor_host_0.json").read_text())
            pair[signed] = {"wall_s": float(m["wall_time_s"]), "cpu_s": _children_cpu_s() - cpu0,
                            "plans_verified": int(host.get("plans_verified", 0)),
                            "verify_ms_mean": float(host.get("verify_ms_mean", 0.0)),
                            "planner_queries": int(m.get("planner_queries", 0)),
                            "vehicles_planned_mean": float(
                                m.get("planner", {}).get("vehicles_planned_mean", 0))}
            if not args.json:
                print(f"rep {rep} {'signed' if signed else 'unsigned'}: "
                      f"stepping {pair[signed]['wall_s']:.1f} s, "
                      f"CPU {pair[signed]['cpu_s']:.1f} s", file=sys.stderr, flush=True)
        rows.append({"rep": rep, "unsigned": pair[False], "signed": pair[True],
                     "wall_ratio": pair[True]["wall_s"] / pair[False]["wall_s"],
                     "cpu_ratio": (pair[True]["cpu_s"] / pair[False]["cpu_s"]
                                   if pair[False]["cpu_s"] else None)})
    ratio = statistics.median(r["wall_ratio"] for r in rows)
    planned = max(1, round(statistics.median(r["signed"]["vehicles_planned_mean"] for r in rows)))
    out = {"layout": args.layout, "density": args.density, "duration_s": args.duration,
           "repeats": args.repeats, "wall_ratio_median": ratio,
           "cpu_ratio_median": statistics.median(r["cpu_ratio"] for r in rows if r["cpu_ratio"] is not None),
           "target_ratio": TARGET_RATIO, "meets_target": ratio <= TARGET_RATIO,
           "per_plan": per_plan_cost_ms(planned), "rows": rows}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for r in rows:
            print(f"rep {r['rep']}: unsigned {r['unsigned']['wall_s']:.1f} s, "
                  f"signed {r['signed']['wall_s']:.1f} s, "
                  f"ratio {r['wall_ratio']:.3f}")
        pp = out["per_plan"]
        print(f"median wall-time ratio signed / unsigned: {ratio:.3f} (target <= {TARGET_RATIO}); "
              f"CPU ratio {out['cpu_ratio_median']:.3f}")
        print(f"one plan of {pp['trajectories']} trajectories ({pp['bytes']} bytes): "
              f"sign {pp['sign_ms']:.3f} ms, "
              f"verify {pp['verify_ms']:.3f} ms")
    return 0
