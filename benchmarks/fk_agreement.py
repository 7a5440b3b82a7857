"""How far dgbench's three forward kinematics agree (the house issue's last duplicate).

The arm's frames were computed three times: `collision.sphere_kernel.frame_stack` (numba, the
compiled collision kernel), the numpy broad phase's own copy of the same chain (for undecided
configurations) and `kinematics.fk_tool0` / `link_frames` (numpy, the IK's and the robot's pose).
This benchmark showed the first two bit-identical on 200,000 configurations (commit 53a2bf7), so
the broad phase now calls the kernel's. The kinematics' chain is another model (from the URDF's
origins composed as matrices) and differs by rounding; merging it would change collision decisions
at the margin, hence rows, hence the benchmark version. This counts where and by how much.

    python benchmarks/fk_agreement.py --configs 200000 --json results/bench/fk_agreement.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

import dgbench  # noqa: F401  first: it pins the numerics before numpy loads (dgbench/numerics.py)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", type=int, default=200_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    from dgbench.collision.sphere_kernel import CONSTANTS, frame_stack
    from dgbench.kinematics import fk_tool0

    q = np.random.default_rng(args.seed).uniform(-math.pi, math.pi, (args.configs, 6))
    F = np.empty((25, 4))
    kernel = np.empty((args.configs, 25, 4))
    for i in range(args.configs):
        frame_stack(q[i], CONSTANTS, F)
        kernel[i] = F
    # tool0 in the base frame from the kinematics, against the stack's: its tool0 pose in S brought
    # back by the base's pose in S (a turn about z, no translation).
    R_base, tool0_S = kernel[:, 0:3, :3], kernel[:, 21:24, :]
    from_stack = np.einsum("nji,njk->nik", R_base, tool0_S)
    k = np.abs(from_stack - fk_tool0(q)[:, :3, :]).reshape(args.configs, -1).max(axis=1)
    report = {
        "command": "benchmarks/fk_agreement.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "configs": args.configs,
        "kinematics_vs_kernel_tool0_differ": int((k > 0).sum()),
        "kinematics_vs_kernel_tool0_max_abs": float(k.max()),
        "kinematics_vs_kernel_tool0_median_abs": float(np.median(k)),
    }
    print(f"{args.configs:,} random configurations: kinematics.fk_tool0 and the kernel's tool0 "
          f"differ in {report['kinematics_vs_kernel_tool0_differ']:,}, by at most "
          f"{report['kinematics_vs_kernel_tool0_max_abs']:.2e} (median {report['kinematics_vs_kernel_tool0_median_abs']:.2e})")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
