"""Ray's overhead against the local executor, in one run, and what a cluster would take.

Runs the same first N trials of a setup through the real runner with `LocalPool(W)` and with
`RayPool(W)` on a local Ray instance, alternated over ``--repeats`` rounds. Times: the whole run
(start-up included) and the steady state (from the first trial's result to the last's). Ray's
overhead per trial is the steady-state difference per trial times the workers (core-seconds).

The projection takes the measured core-seconds per episode plus that overhead, for a 2,000 x 4
leaderboard entry on a ``--cluster-cores`` cluster (this setup's episode cost for all four, a
lower bound where the household setups cost more), and for training, from
``results/bench/training_throughput.json``: each PPO step costs the environment's core-seconds
spread over the workers plus the learner's update time per step, which does not spread.

    python benchmarks/ray_overhead.py --trials 16 --repeats 2 --json results/bench/ray_overhead.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import dgbench  # noqa: F401  first: it pins the numerics before numpy loads (dgbench/numerics.py)

HERE = Path(__file__).resolve().parent


def _timed(pool, spec, trials: int) -> tuple[float, float]:
    t0 = time.perf_counter()
    stamps = [time.perf_counter() for _ in pool.run(spec, list(range(trials + 1)))]
    return stamps[-1] - t0, stamps[-1] - stamps[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setup", default="blocks_3_6")
    ap.add_argument("--trials", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--cluster-cores", type=int, default=64)
    ap.add_argument("--training", type=Path, default=HERE.parent / "results/bench/training_throughput.json")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    from dgbench.plugins import prepare_agent
    from dgbench.ray_executor import RayPool
    from dgbench.runner import LocalPool, RunSpec

    spec = RunSpec(args.setup, prepare_agent("fixed", {"look_ahead": 2, "time_budget": 1}))
    ray_pool = RayPool(args.workers)
    ray_pool.connect()
    rounds = []
    try:
        for _ in range(args.repeats):
            local, ray = _timed(LocalPool(args.workers), spec, args.trials), _timed(ray_pool, spec, args.trials)
            rounds.append({"local_total": local[0], "local_steady": local[1], "ray_total": ray[0], "ray_steady": ray[1]})
    finally:
        ray_pool.close()
    med = {k: statistics.median(r[k] for r in rounds) for k in rounds[0]}
    per_episode = med["local_steady"] * args.workers / args.trials  # core-seconds
    overhead = (med["ray_steady"] - med["local_steady"]) * args.workers / args.trials
    startup = med["ray_total"] - med["ray_steady"]
    cores = args.cluster_cores
    entry = 8000 * (per_episode + max(overhead, 0.0)) / cores + startup
    report = {"command": "benchmarks/ray_overhead.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "setup": args.setup, "trials": args.trials, "workers": args.workers, "rounds": rounds,
              "local_episodes_per_s": args.trials / med["local_steady"], "ray_episodes_per_s": args.trials / med["ray_steady"],
              "core_seconds_per_episode": per_episode, "ray_overhead_core_seconds_per_trial": overhead,
              "ray_startup_seconds": startup, "cluster_cores": cores, "leaderboard_entry_hours": entry / 3600}
    print(f"{args.trials} trials of {args.setup}, {args.workers} workers: local {report['local_episodes_per_s']:.3f} "
          f"episodes/s, Ray {report['ray_episodes_per_s']:.3f} (steady state); Ray's overhead {overhead * 1000:.0f} ms "
          f"per trial (core-seconds), its start-up {startup:.1f} s")
    print(f"a 2,000 x 4 leaderboard entry on {cores} cores: {entry / 3600:.2f} h (at {per_episode:.2f} core-s per episode)")
    if args.training.exists():
        t = json.loads(args.training.read_text())
        steps = t["steps"]
        env_step = t["rollout_seconds"] * t["workers"] / steps  # core-seconds per environment step
        update_step = t["update_seconds"] / steps  # learner seconds per step (not spread over workers)
        total_steps = 150_000 * t["steps_per_episode"]
        hours = total_steps * (env_step / cores + update_step) / 3600
        report["training"] = {"env_core_seconds_per_step": env_step, "update_seconds_per_step": update_step,
                              "steps": total_steps, "hours_on_cluster": hours,
                              "update_share_on_cluster": update_step / (env_step / cores + update_step)}
        print(f"150,000 training episodes ({total_steps / 1e6:.1f} M steps) on {cores} cores: {hours:.1f} h, "
              f"{report['training']['update_share_on_cluster']:.0%} of it in PPO's updates on one learner "
              f"(env {env_step * 1000:.1f} core-ms a step, update {update_step * 1000:.2f} ms a step)")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
