"""Training throughput of `dgbench train mc`, and what the paper's schedule costs at that rate.

Runs a short real training (``--rollouts`` PPO rollouts of ``--n-steps`` steps per worker, on
the real environment) into a temporary folder and reads its log and checkpoint record: environment
steps and episodes per second, steps per episode, and the share of wall time in PPO's updates
(the rest collects rollouts: episodes and the policy's forward passes). Then the cost of the
paper's schedule (std from 1 down by 0.05 every 5,000 episodes to 0.05, on to 150,000 episodes;
`--std-every` compresses both in proportion) for one seed, in hours and core-hours, at that rate.

    python benchmarks/training_throughput.py --variant tl --workers 2 --rollouts 3 \\
        --json results/bench/training_throughput.json

``--from FOLDER`` (a run's seed folder) trains nothing: the same figures over that whole run, from
its log and record, as it ran (beside whatever else the machine did), with its core-seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from dgbench.learning.mc_record import PAPER_EPISODES, PAPER_STD_EVERY


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="tl", choices=["tl", "t", "l"])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rollouts", type=int, default=3)
    ap.add_argument("--n-steps", type=int, default=512)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--from", dest="source", type=Path, default=None, help="a finished or running seed folder to read")
    args = ap.parse_args(argv)

    from dgbench.learning.mc_train import TrainConfig, read_log, read_meta, train

    if args.source is not None:
        rows = read_log(args.source / "episodes.parquet")
        meta = read_meta(args.source / "checkpoint.zip")
        args.variant = meta["variant"]
        args.workers = int(meta["command"].split("--workers ")[1].split()[0]) if "--workers " in meta["command"] else 1
        steps, wall = int(meta["steps"]), float(rows[-1]["wall_time"]) if rows else 0.0
        return _report(args, argv, steps, rows, meta, wall)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"mc_{args.variant}" / "seed_0"
        t0 = time.perf_counter()
        result = train(TrainConfig(args.variant, episodes=10**9, workers=args.workers, out=out, n_steps=args.n_steps,
                                   max_steps=args.rollouts * args.n_steps * args.workers))
        wall = time.perf_counter() - t0
        rows = read_log(out / "episodes.parquet")
        meta = read_meta(out / "checkpoint.zip")
    return _report(args, argv, result.steps, rows, meta, wall)


def _report(args, argv, steps: int, rows: list, meta: dict, wall: float) -> int:
    rollout, update = meta["rollout_seconds"], meta["update_seconds"]
    learn = rollout + update
    eps = len(rows) / learn
    report = {
        "command": "benchmarks/training_throughput.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "variant": args.variant, "workers": args.workers, "steps": steps, "episodes": len(rows),
        "steps_per_episode": steps / max(len(rows), 1), "wall_seconds": wall,
        "cpu_seconds": meta.get("cpu_seconds"), "cpu_seconds_from_episode": meta.get("cpu_seconds_from_episode", 0),
        "rollout_seconds": rollout, "update_seconds": update, "update_share": update / learn,
        "steps_per_second": steps / learn, "episodes_per_second": eps,
        "episodes_per_second_per_core": eps / args.workers,
        "schedules": [],
    }
    per_episode = None
    if report["cpu_seconds"] is not None:  # measured core-seconds: a schedule's cost whatever else the machine did
        counted = len(rows) - int(report["cpu_seconds_from_episode"])
        per_episode = report["core_seconds_per_episode"] = report["cpu_seconds"] / max(counted, 1)
    for every in (PAPER_STD_EVERY, 1000, 500, 250):
        episodes = PAPER_EPISODES * every // PAPER_STD_EVERY
        hours = episodes / eps / 3600
        report["schedules"].append({"std_every": every, "episodes": episodes, "hours": hours,
                                    "core_hours": hours * args.workers,
                                    "core_hours_measured": None if per_episode is None else episodes * per_episode / 3600})
    print(f"mc_{args.variant}, {args.workers} workers: {steps} steps, {len(rows)} episodes "
          f"({report['steps_per_episode']:.0f} steps each) in {learn:.0f} s: {report['steps_per_second']:.1f} steps/s, "
          f"{eps:.3f} episodes/s ({report['episodes_per_second_per_core']:.3f} per core); PPO updates "
          f"{report['update_share']:.1%} of the time")
    if args.source is not None and rows:  # the curve's level: running success (past 1,000 episodes) at each 1,000
        import numpy as np

        ok = np.cumsum([0.0] + [float(r["success"]) for r in rows])
        i = np.arange(1, len(rows) + 1)
        running = (ok[i] - ok[np.maximum(0, i - 1000)]) / np.minimum(i, 1000)
        marks = {int(n): float(running[n - 1]) for n in range(1000, len(rows) + 1, 1000)}
        report["running_success_every_1000"] = marks
        if len(rows) > 1000:
            late = running[1000:]
            report["running_success_range_after_1000"] = [float(late.min()), float(late.max())]
            print(f"  running success after episode 1,000: {late.min():.3f} to {late.max():.3f}; at each 1,000: "
                  + " ".join(f"{v:.3f}" for v in marks.values()))
    if per_episode is not None:
        print(f"  {report['cpu_seconds'] / 3600:.2f} core-hours measured over episodes "
              f"{report['cpu_seconds_from_episode']:,}-{len(rows):,}: {per_episode:.2f} core-s per episode")
    for s in report["schedules"]:
        measured = "" if s["core_hours_measured"] is None else f"; {s['core_hours_measured']:.1f} core-hours measured"
        print(f"  std every {s['std_every']:>5} episodes: {s['episodes']:>7,} episodes = {s['hours']:.1f} h "
              f"({s['core_hours']:.1f} core-hours of wall x workers{measured}) per seed")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
