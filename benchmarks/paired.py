"""Two runs of one setup paired on the trials both ran: each's success, the difference with its
95 % Newcombe interval, the trials only one of the two succeeded on, and McNemar's exact p (what
`dgbench score --against` gives within one results folder, for runs in different folders: a
sweep's point against a leaderboard run).

    python benchmarks/paired.py results/cluttered_household/mc_tl.parquet \\
        "results/sweeps/fig5/cluttered_household/fixed_look_ahead=1_time_budget=1.parquet"
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path, help="a run's trial table")
    ap.add_argument("b", type=Path, help="the run it is paired against")
    args = ap.parse_args(argv)

    from dgbench.results.score import load_run, paired_row

    a, b = load_run(args.a), load_run(args.b)
    if a.setup != b.setup or a.benchmark_version != b.benchmark_version:
        print(f"not comparable: {a.setup} {a.benchmark_version} against {b.setup} {b.benchmark_version}", file=sys.stderr)
        return 2
    r = paired_row(a, b)
    print(f"{a.agent} against {b.agent} on {r['n_common']} common {a.setup} trials: {r['success_rate']:.3f} vs "
          f"{r['success_rate_against']:.3f}, difference {r['difference']:+.3f} [{r['ci_low']:+.3f}, {r['ci_high']:+.3f}], "
          f"only {a.agent} succeeded on {r['b']}, only {b.agent} on {r['c']}, McNemar's exact p = {r['mcnemar_p']:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
