"""How far apart the trials' start configurations are: for each trial of a suite, the largest
joint difference to the nearest other trial's start (Chebyshev distance), so whether an agent's
first observed joints name its trial in a public suite (docs/sandbox.md).

    python benchmarks/start_separation.py --json results/bench/start_separation.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from dgbench.scenario.setups import MAIN_SETUPS
from dgbench.scenario.suites import load_setup


def separation(setup: str) -> dict:
    starts = np.array([t.robot_start for t in load_setup(setup).trials], dtype=float)
    gap, _ = cKDTree(starts).query(starts, k=2, p=np.inf)  # [0] is the trial itself
    nearest = gap[:, 1]
    return {"setup": setup, "trials": len(starts), "min_rad": float(nearest.min()), "median_rad": float(np.median(nearest))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    rows = [separation(s) for s in MAIN_SETUPS]
    for r in rows:
        print(f"{r['setup']:20s} {r['trials']} trials: nearest other start at least {r['min_rad']:.3f} rad, "
              f"median {r['median_rad']:.3f} rad")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
