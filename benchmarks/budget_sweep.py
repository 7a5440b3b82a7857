"""Statistics of the paper's Fig. 5 protocol: per point success with 95 % intervals, paired tests.

T_L fixed at 2 s with T_T in {0.05, 0.1, 0.25, 0.5, 1, 2, 4} s, and T_T fixed at 1 s with T_L in
{0, 1, 2, 3, 4, 6, 8} s; each point a `fixed` run of the first N frozen trials. The points are
those of ``dgbench sweep params`` (same runs, same rows, in ``results/sweeps/fig5/<setup>/``),
which also draws the figure; this script adds, from the trial tables only, the exact McNemar
test of every budget against the smallest and the largest and of every look-ahead against the
centre's (the trials are paired), a
chi-square test of equal success over the budgets and over the look-aheads, and the share of
each point's plans that spent their whole budget (from the iteration tables, when stored:
``dgbench sweep params`` stores none; the committed json's shares are of points rerun with
``dgbench run --agent fixed --param ... --iterations full --out DIR``, then ``--out DIR`` here).
Without ``--summary-only`` it runs the missing points first (resumable), through ``dgbench run``;
``--sweep budget`` runs only the budget half (household, ``results/bench/fig5``).
Writes ``results/bench/fig5_<setup>.json``.

    dgbench sweep params --setup blocks_3_6 --trials 300 --with results      # the runs and the figure
    python benchmarks/budget_sweep.py --setup blocks_3_6 --trials 300 --summary-only
    python benchmarks/budget_sweep.py --setup household --trials 300 --sweep budget --out results/bench/fig5
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

BUDGETS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0)
LOOK_AHEADS = (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0)
FIXED_LOOK_AHEAD, FIXED_BUDGET = 2.0, 1.0


def _label(look_ahead: float, budget: float) -> str:
    from dgbench.plugins import prepare_agent

    return prepare_agent("fixed", {"look_ahead": look_ahead, "time_budget": budget}).label


def _sweep(kinds) -> list[tuple[str, float, float]]:
    return ([("budget", FIXED_LOOK_AHEAD, b) for b in BUDGETS] if "budget" in kinds else []) + \
           ([("look_ahead", la, FIXED_BUDGET) for la in LOOK_AHEADS] if "look_ahead" in kinds else [])


def points(kinds=("budget", "look_ahead")) -> list[tuple[str, float, float]]:
    pts = _sweep(kinds)
    seen, out = set(), []
    for kind, la, tt in pts:
        if (la, tt) not in seen:  # (2, 1) is on both sweeps: run once
            seen.add((la, tt))
            out.append((kind, la, tt))
    return out


def run_points(setup: str, trials: int, workers: int, out: Path, kinds) -> None:
    for _, la, tt in points(kinds):
        cmd = [sys.executable, "-m", "dgbench.cli", "run", "--agent", "fixed", "--param", f"look_ahead={la:g}",
               "--param", f"time_budget={tt:g}", "--setup", setup, "--trials", str(trials), "--workers", str(workers),
               "--out", str(out)]
        print(" ".join(cmd[2:]), flush=True)
        subprocess.run(cmd, check=True)


def summarise(setup: str, trials: int, out: Path, kinds=("budget", "look_ahead")) -> dict:
    from scipy.stats import chi2_contingency

    from dgbench.results.score import mcnemar_exact, wilson_interval

    def column(table, name):
        return np.array(table.column(name).to_pylist())

    def load(la, tt):
        path = out / setup / f"{_label(la, tt)}.parquet"
        t = pq.read_table(path, columns=["trial_id", "success", "grasp_time"])
        ids, ok, gt = column(t, "trial_id"), column(t, "success").astype(bool), column(t, "grasp_time")
        keep = ids < trials
        ids, ok, gt = ids[keep], ok[keep], gt[keep]
        row = {"look_ahead": la, "time_budget": tt, "trials": int(len(ids)), "success": float(ok.mean()),
               "ci95": list(wilson_interval(int(ok.sum()), len(ok))),
               "grasp_time_median": float(np.median(gt[ok].astype(float))) if ok.any() else None}
        ipath = path.with_name(path.name.replace(".parquet", ".iterations.parquet"))
        if ipath.exists():
            it = pq.read_table(ipath, columns=["trial_id", "grasp_ok", "plan_success", "plan_time", "time_budget"])
            sel = (column(it, "trial_id") < trials) & column(it, "grasp_ok").astype(bool)
            whole = ~column(it, "plan_success").astype(bool) & (column(it, "plan_time") >= column(it, "time_budget") - 1e-9)
            if sel.any():  # an empty table: a run that stored no iteration rows
                row["plans_spending_whole_budget"] = float(whole[sel].mean())
        return row, dict(zip(ids.tolist(), ok.tolist()))

    report = {"setup": setup, "trials": trials, "budget_sweep": [], "look_ahead_sweep": []}
    successes = {}
    for kind, la, tt in _sweep(kinds):
        row, s = load(la, tt)
        report[f"{kind}_sweep"].append(row)
        successes[(la, tt)] = s

    def paired(a, b) -> dict:
        common = sorted(set(successes[a]) & set(successes[b]))
        x = np.array([successes[a][k] for k in common])
        y = np.array([successes[b][k] for k in common])
        only_a, only_b = int((x & ~y).sum()), int((~x & y).sum())
        return {"a": list(a), "b": list(b), "n": len(common), "difference": float(x.mean() - y.mean()),
                "only_a": only_a, "only_b": only_b, "mcnemar_p": float(mcnemar_exact(only_a, only_b))}

    if "budget" not in kinds:
        return report
    small, large = (FIXED_LOOK_AHEAD, BUDGETS[0]), (FIXED_LOOK_AHEAD, BUDGETS[-1])
    report["budget_paired"] = [paired((FIXED_LOOK_AHEAD, b), large) for b in BUDGETS[:-1]] + \
                              [paired((FIXED_LOOK_AHEAD, b), small) for b in BUDGETS[1:]]
    def counts(key):
        v = np.array(list(successes[key].values()))
        return [int(v.sum()), int((~v).sum())]

    table = [counts((FIXED_LOOK_AHEAD, b)) for b in BUDGETS]
    chi2, p, dof, _ = chi2_contingency(np.array(table))
    report["budget_chi2"] = {"chi2": float(chi2), "dof": int(dof), "p": float(p)}
    if "look_ahead" not in kinds:
        return report
    table = [counts((la, FIXED_BUDGET)) for la in LOOK_AHEADS]
    chi2, p, dof, _ = chi2_contingency(np.array(table))
    report["look_ahead_chi2"] = {"chi2": float(chi2), "dof": int(dof), "p": float(p)}
    centre = (FIXED_LOOK_AHEAD, FIXED_BUDGET)
    report["look_ahead_paired"] = [paired((la, FIXED_BUDGET), centre) for la in LOOK_AHEADS if (la, FIXED_BUDGET) != centre]
    return report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setup", default="blocks_3_6")
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("results/sweeps/fig5"), help="the sweep's results folder")
    ap.add_argument("--summary-only", action="store_true", help="only summarise the stored runs")
    ap.add_argument("--sweep", choices=("both", "budget", "look_ahead"), default="both")
    args = ap.parse_args()
    kinds = ("budget", "look_ahead") if args.sweep == "both" else (args.sweep,)
    if not args.summary_only:
        run_points(args.setup, args.trials, args.workers, args.out, kinds)
    report = summarise(args.setup, args.trials, args.out, kinds)
    Path("results/bench").mkdir(parents=True, exist_ok=True)
    Path(f"results/bench/fig5_{args.setup}.json").write_text(json.dumps(report, indent=1))
    for key in ("budget_sweep", "look_ahead_sweep"):
        for r in report[key]:
            whole = r.get("plans_spending_whole_budget")
            print(f"T_L={r['look_ahead']:<4g} T_T={r['time_budget']:<5g} success {r['success']:.3f} "
                  f"[{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}]" + (f"  whole-budget plans {whole:.1%}" if whole is not None else ""))
    print("budgets, chi-square:", report.get("budget_chi2"), " look-aheads:", report.get("look_ahead_chi2"))
    for pr in report.get("budget_paired", []) + report.get("look_ahead_paired", []):
        print(f"  {pr['a']} vs {pr['b']}: {pr['difference']:+.3f} (McNemar p = {pr['mcnemar_p']:.3f}, n = {pr['n']})")


if __name__ == "__main__":
    main()
