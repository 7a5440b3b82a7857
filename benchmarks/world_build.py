"""How long it takes to build a trial's PyBullet world (new DIRECT client, robot, obstacles,
conveyor, target), per setup: median and 90th percentile over the first N trials.

    python benchmarks/world_build.py [--trials 50]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dgbench.scenario.setups import MAIN_SETUPS
from dgbench.scenario.suites import load_setup
from dgbench.sim.world import World


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=50)
    args = ap.parse_args()
    World(load_setup(MAIN_SETUPS[0]).trials[0]).close()  # warm the URDF cache and imports
    print(f"{'setup':22s} {'median ms':>10s} {'p90 ms':>8s}  (first {args.trials} trials)")
    for name in MAIN_SETUPS:
        times = []
        for trial in load_setup(name).trials[: args.trials]:
            t0 = time.perf_counter()
            w = World(trial)
            times.append(time.perf_counter() - t0)
            w.close()
        ms = np.array(times) * 1e3
        print(f"{name:22s} {np.median(ms):10.1f} {np.percentile(ms, 90):8.1f}")


if __name__ == "__main__":
    main()
