"""What agents chose and what it led to, from their iteration tables, side by side.

For each run (a trial table whose iteration table is stored: the first 50 trials of a
leaderboard run, or every trial of a `--iterations full` run), over the trials that have
iteration rows: success, the outcomes, iterations per trial, the look-ahead and time budget
chosen (mean, 10th / 50th / 90th percentiles), the clock charged per iteration, the share of
plans found, and the share of iterations at a far look-ahead. The evidence behind a closing
note's "why" (e.g. Online-IK's far look-ahead, a meta-controller's departures from the grid).

    python benchmarks/iteration_summary.py results/blocks_3_6/grid_search.parquet results/blocks_3_6/online_ik.parquet
"""

from __future__ import annotations

import argparse
import collections
import statistics as st
import sys
from pathlib import Path

import pyarrow.parquet as pq

FAR = 4.0  # s: a look-ahead past the middle of the range counts as far


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def summarise(run: Path) -> dict:
    from dgbench.results.store import iterations_path_for, read_table
    from dgbench.results.trace import short_agent

    trials = read_table(run).to_pydict()
    its_path = iterations_path_for(run)
    if not its_path.exists():
        raise SystemExit(f"{run}: no iteration table beside it ({its_path.name}); rerun with --iterations full")
    its = pq.read_table(its_path).to_pydict()
    ids = set(its["trial_id"])
    if not ids:
        raise SystemExit(f"{its_path}: no iteration rows")
    rows = [i for i, t in enumerate(trials["trial_id"]) if t in ids]
    la, tb, charged = its["look_ahead"], its["time_budget"], its["charged"]
    n = len(la)
    return {
        "run": f"{run.parent.name}/{short_agent(run.stem)}",
        "trials": len(rows),
        "success": sum(trials["success"][i] for i in rows) / len(rows),
        "outcomes": dict(collections.Counter(trials["outcome"][i] for i in rows).most_common()),
        "iterations_per_trial": n / len(rows),
        "look_ahead": (st.fmean(la), _pct(la, 0.1), _pct(la, 0.5), _pct(la, 0.9)),
        "time_budget": (st.fmean(tb), _pct(tb, 0.1), _pct(tb, 0.5), _pct(tb, 0.9)),
        "charged_per_iteration": st.fmean(charged),
        "plans_found": sum(its["plan_success"]) / n,
        "far_share": sum(x > FAR for x in la) / n,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="trial tables (<setup>/<agent>.parquet)")
    args = ap.parse_args()
    from dgbench.results.store import ResultsError

    try:
        out = [summarise(r) for r in args.runs]
    except ResultsError as e:
        raise SystemExit(f"iteration_summary: {e}") from None
    print("| run | trials | success | iterations / trial | T_L mean (p10 / p50 / p90) s | T_T mean (p10 / p50 / p90) s "
          f"| charged s / iteration | plans found | T_L > {FAR:g} s | outcomes |")
    print("|---|---:|---:|---:|---|---|---:|---:|---:|---|")
    for s in out:
        def q(v):
            return f"{v[0]:.2f} ({v[1]:.2f} / {v[2]:.2f} / {v[3]:.2f})"
        print(f"| {s['run']} | {s['trials']} | {s['success']:.3f} | {s['iterations_per_trial']:.1f} | {q(s['look_ahead'])} | "
              f"{q(s['time_budget'])} | {s['charged_per_iteration']:.3f} | {s['plans_found']:.3f} | {s['far_share']:.3f} | "
              f"{', '.join(f'{k} {v}' for k, v in s['outcomes'].items())} |")


if __name__ == "__main__":
    sys.exit(main())
