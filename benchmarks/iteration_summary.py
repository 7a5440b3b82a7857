"""What agents chose and what it led to, from their iteration tables, side by side.

For each run (a trial table whose iteration table is stored: the first 50 trials of a
leaderboard run, or every trial of a `--iterations full` run), over the trials that have
iteration rows: success, the outcomes, iterations per trial, the look-ahead and time budget
chosen (mean, 10th / 50th / 90th percentiles), the clock charged per iteration, the share of
plans found, and the share of iterations at a far look-ahead. The evidence behind a closing
note's "why" (e.g. Online-IK's far look-ahead, a meta-controller's departures from the grid).

`--by obstacles | trajectory | distance` adds a table of the median look-ahead and time budget
per group: the trial's obstacle count or trajectory type (from the frozen suite), or the end
effector's distance to the target at the iteration. It shows what a choice depends on.

    python benchmarks/iteration_summary.py results/blocks_3_6/grid_search.parquet results/blocks_3_6/online_ik.parquet
    python benchmarks/iteration_summary.py results/blocks_7_9/mc_l.parquet results/blocks_7_9/mc_tl.parquet --by obstacles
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


DISTANCE_BINS = (0.2, 0.4, 0.6, 0.8, 1.0, 1.5)  # m


def grouped(run: Path, by: str) -> tuple[str, dict[str, tuple[float, float, int, int]]]:
    """Per group: median look-ahead, median time budget, iterations, trials."""
    from dgbench.results.store import iterations_path_for
    from dgbench.results.trace import short_agent

    its = pq.read_table(iterations_path_for(run)).to_pydict()
    if by == "distance":
        def label(d):
            upper = next((b for b in DISTANCE_BINS if d < b), None)
            return f"< {upper:g} m" if upper is not None else f">= {DISTANCE_BINS[-1]:g} m"
        keys = [label(d) for d in its["ee_target_distance"]]
        order = [f"< {b:g} m" for b in DISTANCE_BINS] + [f">= {DISTANCE_BINS[-1]:g} m"]
    else:
        from dgbench.scenario.suites import load_setup

        suite = {t.trial_id: t for t in load_setup(its["setup"][0]).trials}
        of = (lambda t: f"{len(t.obstacles)} obstacles") if by == "obstacles" else (lambda t: t.trajectory.kind)
        keys = [of(suite[i]) for i in its["trial_id"]]
        order = sorted(set(keys), key=lambda k: (len(k), k))
    groups: dict[str, list[int]] = collections.defaultdict(list)
    for row, k in enumerate(keys):
        groups[k].append(row)
    out = {}
    for k in order:
        if k in groups:
            rows = groups[k]
            out[k] = (st.median(its["look_ahead"][r] for r in rows), st.median(its["time_budget"][r] for r in rows),
                      len(rows), len({its["trial_id"][r] for r in rows}))
    return f"{run.parent.name}/{short_agent(run.stem)}", out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="trial tables (<setup>/<agent>.parquet)")
    ap.add_argument("--by", choices=["obstacles", "trajectory", "distance"], help="also the median choices per group")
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
    if args.by:
        print(f"\nmedian T_L / T_T in s by {args.by} (iterations, trials):\n")
        print("| run | group | T_L p50 | T_T p50 | iterations | trials |")
        print("|---|---|---:|---:|---:|---:|")
        for r in args.runs:
            name, groups = grouped(r, args.by)
            for k, (la, tb, n, m) in groups.items():
                print(f"| {name} | {k} | {la:.2f} | {tb:.2f} | {n} | {m} |")


if __name__ == "__main__":
    sys.exit(main())
