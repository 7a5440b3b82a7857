"""What the planning scene pays for a configuration the compiled certificates leave undecided:
the kernel's own record of what is left (``BroadPhase.residual``, production) against the numpy
broad phase that gave the residual before (``dgbench/calibration/broad_phase_numpy.py``), and what PyBullet
then tests for each (``PlanningScene._decided``).

Configurations: IK solutions near each setup's first-trial obstacles (inflated as the episode
plans), the configurations on edges from HOME to them, and configurations near the contacts
along edges between them, as the broad-phase tests draw them (``dgbench.calibration.near_contact``); only those the kernel leaves
undecided count. Both paths answer every one of them with
``Robot.in_collision``'s answer (any difference is reported: there must be none). The machine is
shared: the two are timed in alternation on chunks of the same configurations, best of
``--repeat``, and only ratios within this run mean something.

    python benchmarks/residual_cost.py --configs 1500 --json results/bench/residual_cost.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import dgbench  # noqa: F401  first: it pins the numerics before numpy loads (dgbench/numerics.py)

CHUNK = 50


def main() -> None:
    import numpy as np
    from collision_checks import _time as _best  # beside this script: best of `repeat` timings of fn over qs

    from dgbench.calibration.broad_phase_numpy import NumpyBroadPhase
    from dgbench.calibration.near_contact import near_contacts, near_obstacles
    from dgbench.collision.broad_phase import Residual
    from dgbench.collision.planning_scene import PlanningScene
    from dgbench.collision.sphere_kernel import UNDECIDED
    from dgbench.pipeline.episode import PLANNING_MARGIN, inflated
    from dgbench.scenario.suites import load_setup

    ap = argparse.ArgumentParser()
    ap.add_argument("--setups", nargs="*", default=["blocks_3_6", "blocks_7_9", "household", "cluttered_household"])
    ap.add_argument("--configs", type=int, default=1500, help="near-obstacle configurations drawn per setup")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    out: dict = {"setups": {}}
    with PlanningScene() as scene:
        for setup in args.setups:
            scene.set_obstacles(inflated(load_setup(setup).trials[0].obstacles, PLANNING_MARGIN))
            b, ref, bodies = scene.broad_phase, NumpyBroadPhase(scene.broad_phase), scene.obstacle_ids
            near = near_obstacles(scene, scene.obstacles, rng, args.configs)
            drawn = np.concatenate([near, near_contacts(scene, near, rng, args.configs // 10)])
            qs = [q for q in drawn if b.classify(q) == UNDECIDED]
            mine, theirs = [b.residual(q) for q in qs], [ref.check(q) for q in qs]
            want = [not scene.robot.in_collision(q, bodies) for q in qs]
            mismatches = sum(scene._decided(q, m) != w or scene._decided(q, t) != w for q, m, t, w in zip(qs, mine, theirs, want))

            def tests(r) -> int:
                return 0 if not isinstance(r, Residual) else len(r.obstacle_pairs) + len(r.self_pairs) + len(r.ground)

            t = {"kernel": 0.0, "numpy": 0.0, "kernel+pybullet": 0.0, "numpy+pybullet": 0.0}
            for i in range(0, len(qs), CHUNK):  # alternate, so that load changes hit both alike
                chunk = qs[i : i + CHUNK]
                order = ("kernel", "numpy") if (i // CHUNK) % 2 else ("numpy", "kernel")
                for name in order:
                    find = b.residual if name == "kernel" else ref.check
                    t[name] += _best(find, chunk, args.repeat)
                    t[name + "+pybullet"] += _best(lambda q, find=find: scene._decided(q, find(q)), chunk, args.repeat)
            n = max(len(qs), 1)
            row = {
                "drawn": len(drawn),
                "undecided": len(qs),
                "mismatches": int(mismatches),
                "tests_left": {"kernel": sum(map(tests, mine)) / n, "numpy": sum(map(tests, theirs)) / n},
                "decided_by_kernel_record": int(sum(isinstance(m, bool) for m in mine)),
                "us_per_config": {k: 1e6 * v / n for k, v in t.items()},
            }
            out["setups"][setup] = row
            us = row["us_per_config"]
            print(f"{setup}: {len(qs)} undecided, mismatches {mismatches}; tests left for PyBullet "
                  f"{row['tests_left']['kernel']:.1f} (kernel) vs {row['tests_left']['numpy']:.1f} (numpy); "
                  f"residual {us['kernel']:.1f} vs {us['numpy']:.1f} us, with PyBullet "
                  f"{us['kernel+pybullet']:.0f} vs {us['numpy+pybullet']:.0f} us")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
