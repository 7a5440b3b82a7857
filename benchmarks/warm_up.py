"""What loading the compiled code in the worker saves each forked episode.

A worker warms up before it forks its episodes; whatever compiled (numba) function it has not
called yet, every episode loads again from the disk cache at its first call. This times the
same episodes forked from a worker warmed two ways, alternated trial by trial in one run
(this machine is shared and noisy):

- ``collision``: the planning scene's own warm-up (when the README's figure was measured, the
  non-recording classify tests only; since the checks became one recording call, it loads
  those, so on later trees the two ways differ by the IK and the edge interpolation alone),
- ``full``: :func:`dgbench.pipeline.episode.warm_up` (also the IK, the planner's edge
  interpolation).

Each (trial, way) gets a fresh process (forked from this one, which has called nothing
compiled) that warms up, untimed, and then forks the episode as the runner's worker does;
the episode is timed from the fork to its result. The rows are checked equal.

    python benchmarks/warm_up.py --setup household --agent random --trials 30 --json results/bench/warm_up.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import dgbench  # noqa: F401  first: it pins the numerics before numpy loads (dgbench/numerics.py)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from forking import forked  # noqa: E402  (benchmarks/forking.py, beside this script)

WAYS = ("collision", "full")


def _worker(way: str, setup: str, agent_name: str, trial_index: int) -> dict:
    """A worker warmed up `way`, forking one episode; its wall time and trial row."""
    from dgbench.collision.planning_scene import warm_up as warm_up_collision
    from dgbench.pipeline.episode import Prebuilt, run_episode, warm_up
    from dgbench.pipeline.motion_planner import seed_ompl
    from dgbench.plugins import prepare_agent
    from dgbench.scenario.grasps import load_grasps
    from dgbench.scenario.suites import load_setup
    from dgbench.seeding import derive_seed
    from dgbench.sim.assets import robot_urdf

    spec = prepare_agent(agent_name, {})
    agent, grasps = spec.build(), load_grasps()
    trial = load_setup(setup).trials[trial_index]
    robot_urdf()
    (warm_up if way == "full" else warm_up_collision)()
    prebuilt = Prebuilt.build()

    def episode():
        seed_ompl(derive_seed(trial.seed, "planner"))
        return run_episode(setup, trial, agent, spec.label, grasps[trial.object], prebuilt=prebuilt).trial.to_dict()

    t0 = time.perf_counter()
    status, row = forked(episode)
    wall = time.perf_counter() - t0
    if status != "ok":
        raise RuntimeError(row)
    return {"wall": wall, "row": row}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--setup", default="household")
    ap.add_argument("--agent", default="random")
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    walls = {w: [] for w in WAYS}
    for i in range(args.trials):
        rows = {}
        for way in (WAYS if i % 2 == 0 else WAYS[::-1]):  # alternate which way goes first
            status, out = forked(_worker, way, args.setup, args.agent, i)
            if status != "ok":
                sys.exit(f"trial {i}, {way}: {out}")
            walls[way].append(out["wall"])
            rows[way] = json.dumps(out["row"], sort_keys=True, default=str)
        if rows["collision"] != rows["full"]:
            sys.exit(f"trial {i}: the two warm-ups gave different trial rows")
        print(f"trial {i:3d}: collision {walls['collision'][-1]:.3f} s, full {walls['full'][-1]:.3f} s", flush=True)
    saved = [c - f for c, f in zip(walls["collision"], walls["full"])]
    fig = {
        "command": "benchmarks/warm_up.py " + " ".join(sys.argv[1:]),
        "setup": args.setup, "agent": args.agent, "trials": args.trials,
        "seconds_per_episode": {w: statistics.fmean(v) for w, v in walls.items()},
        "saved_per_episode_s": {"mean": statistics.fmean(saved), "median": statistics.median(saved)},
        "full_over_collision": statistics.fmean(walls["full"]) / statistics.fmean(walls["collision"]),
        "rows_equal": True,
    }
    print(json.dumps(fig, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=1) + "\n")


if __name__ == "__main__":
    main()
