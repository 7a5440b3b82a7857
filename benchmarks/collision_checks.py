"""Collision checks per second: PyBullet alone (``Robot.in_collision``) against the planning
scene's broad phase + PyBullet (``PlanningScene.is_valid``), on the same configurations.

Per setup, the first trials' scenes (obstacles inflated by the planning margin, as the
episode plans) and two workloads:

- ``planning``: the configurations BiRRT checks while planning from the trial's start to
  collision-free IK solutions of tcp poses near the obstacles (recorded on the old path);
- ``random``: uniform in the joint limits.

Both paths answer every configuration; any difference is reported (there must be none).
The machine is shared: the two paths are timed in alternation on chunks of the same
configurations, best of ``--repeat`` per chunk, and only their ratio within this run means
something. Also reports the broad phase's share of certified checks (free, or certainly
colliding: a link below the ground) and what ``set_obstacles`` costs it.

    python benchmarks/collision_checks.py --trials 2 --json checks.json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

CHUNK = 100


class _Recorder:
    """Stands in for the planning scene in ``plan``: answers with the old path, records."""

    def __init__(self, scene) -> None:
        self.scene = scene
        self.qs: list[np.ndarray] = []
        self.checks = 0

    def is_valid(self, q) -> bool:
        from dgbench.kinematics import JOINT_LOWER, JOINT_UPPER

        self.checks += 1
        q = np.asarray(q, dtype=float)
        if (q < JOINT_LOWER).any() or (q > JOINT_UPPER).any():
            return False
        self.qs.append(q.copy())
        return not self.scene.robot.in_collision(q, self.scene.obstacle_ids)


def _goals(scene, obstacles, rng, n: int) -> list[np.ndarray]:
    """Collision-free IK solutions (old path) of top-down tcp poses 4 to 15 cm above or beside obstacles."""
    from dgbench import kinematics

    goals = []
    for _ in range(200 * n):
        if len(goals) >= n:
            break
        o = obstacles[rng.integers(len(obstacles))]
        p = np.asarray(o.position) + rng.uniform(-1, 1, 3) * (np.asarray(o.size) / 2 + rng.uniform(0.04, 0.15))
        if p[2] < 0.05 or np.hypot(p[0], p[1]) > 0.8:
            continue
        yaw = rng.uniform(-np.pi, np.pi)
        T = np.eye(4)
        T[:3, :3] = np.array([[np.cos(yaw), np.sin(yaw), 0.0], [np.sin(yaw), -np.cos(yaw), 0.0], [0.0, 0.0, -1.0]])
        T[:3, 3] = p
        for q in kinematics.ik(T):
            if not scene.robot.in_collision(q, scene.obstacle_ids):
                goals.append(q)
                break
    return goals


def _time(fn, qs, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for q in qs:
            fn(q)
        best = min(best, time.perf_counter() - t0)
    return best


def _measure(scene, qs: np.ndarray, repeat: int) -> dict:
    old_fn = lambda q: not scene.robot.in_collision(q, scene.obstacle_ids)  # noqa: E731
    old_answers = [old_fn(q) for q in qs]
    new_answers = [scene.is_valid(q) for q in qs]
    t_old = t_new = 0.0
    for i in range(0, len(qs), CHUNK):  # alternate, so that load changes hit both paths alike
        chunk = qs[i : i + CHUNK]
        if (i // CHUNK) % 2:
            t_new += _time(scene.is_valid, chunk, repeat)
            t_old += _time(old_fn, chunk, repeat)
        else:
            t_old += _time(old_fn, chunk, repeat)
            t_new += _time(scene.is_valid, chunk, repeat)
    verdicts = [scene.broad_phase.residual(q) for q in qs]
    return {
        "n": len(qs),
        "mismatches": int(sum(a != b for a, b in zip(old_answers, new_answers))),
        "valid": float(np.mean(old_answers)),
        "t_old": t_old,
        "t_new": t_new,
        "free": int(sum(v is True for v in verdicts)),
        "colliding": int(sum(v is False for v in verdicts)),
    }


def main() -> None:
    from dgbench.collision.planning_scene import PlanningScene
    from dgbench.pipeline import motion_planner as mp
    from dgbench.pipeline.episode import PLANNING_MARGIN, inflated
    from dgbench.scenario.suites import load_setup

    ap = argparse.ArgumentParser()
    ap.add_argument("--setups", nargs="*", default=["blocks_3_6", "blocks_7_9", "household", "cluttered_household"])
    ap.add_argument("--trials", type=int, default=2, help="first trials of each setup")
    ap.add_argument("--plans", type=int, default=4, help="plans per trial")
    ap.add_argument("--budget", type=int, default=1500, help="checks per plan")
    ap.add_argument("--random", type=int, default=1000, help="random configurations per trial")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    mp.seed_ompl(0)
    rng = np.random.default_rng(0)
    out = {}
    with PlanningScene() as scene:
        for setup in args.setups:
            rows = {"planning": [], "random": []}
            t_set = [0.0, 0.0]
            for trial in load_setup(setup).trials[: args.trials]:
                obstacles = inflated(trial.obstacles, PLANNING_MARGIN)
                scene.set_obstacles(obstacles)
                t0 = time.perf_counter()
                for _ in range(20):
                    scene.set_obstacles(obstacles)  # bodies unchanged: the broad phase's update only
                t1 = time.perf_counter()
                for _ in range(20):
                    scene.broad_phase.set_obstacles(obstacles)
                t_set[0] += (t1 - t0) / 20
                t_set[1] += (time.perf_counter() - t1) / 20
                recorder = _Recorder(scene)
                for goal in _goals(scene, obstacles, rng, args.plans):
                    mp.plan(recorder, np.asarray(trial.robot_start, dtype=float), goal, args.budget)
                qs = np.array(recorder.qs).reshape(-1, 6)
                rows["planning"].append(_measure(scene, qs, args.repeat))
                rows["random"].append(_measure(scene, rng.uniform(-np.pi, np.pi, (args.random, 6)), args.repeat))
            out[setup] = {"set_obstacles_us": 1e6 * t_set[0] / args.trials, "broad_phase_set_obstacles_us": 1e6 * t_set[1] / args.trials}
            for workload, rs in rows.items():
                n = sum(r["n"] for r in rs)
                t_old, t_new = sum(r["t_old"] for r in rs), sum(r["t_new"] for r in rs)
                res = out[setup][workload] = {
                    "checks": n,
                    "mismatches": sum(r["mismatches"] for r in rs),
                    "valid": sum(r["valid"] * r["n"] for r in rs) / n,
                    "old_checks_per_s": n / t_old,
                    "new_checks_per_s": n / t_new,
                    "speedup": t_old / t_new,
                    "certified_free": sum(r["free"] for r in rs) / n,
                    "certified_colliding": sum(r["colliding"] for r in rs) / n,
                }
                print(
                    f"{setup:20s} {workload:8s} n={n:6d} valid {res['valid']:.2f}  old {res['old_checks_per_s']:7.0f}/s  "
                    f"new {res['new_checks_per_s']:7.0f}/s  x{res['speedup']:.2f}  certified free {res['certified_free']:.2f} "
                    f"colliding {res['certified_colliding']:.2f}  mismatches {res['mismatches']}",
                    flush=True,
                )
            print(f"{setup:20s} set_obstacles {out[setup]['set_obstacles_us']:.0f} us, of which the broad phase "
                  f"{out[setup]['broad_phase_set_obstacles_us']:.0f} us", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
