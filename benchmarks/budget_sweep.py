"""The paper's Fig. 5 protocol: one meta-parameter swept, the other fixed, success with 95 % intervals.

T_L fixed at 2 s with T_T in {0.05, 0.1, 0.25, 0.5, 1, 2, 4} s, and T_T fixed at 1 s with T_L in
{0, 1, 2, 3, 4, 6, 8} s; each point a `fixed` run of the first N frozen trials through the
real runner (resumable: the same command carries on), stored under
``results/bench/fig5/<setup>/``. Then, from the trial tables only: each point's success rate
with its Wilson interval, the exact McNemar test of every budget against the smallest and
the largest (the trials are paired), a chi-square test of equal success over the budgets,
and the share of each point's plans that spent their whole budget (from the iteration
tables, when there). Writes ``results/bench/fig5_<setup>.json`` and ``docs/fig5_<setup>.png``.

    python benchmarks/budget_sweep.py --setup blocks_3_6 --trials 300 --workers 2
    python benchmarks/budget_sweep.py --setup blocks_3_6 --trials 300 --summary-only
    python benchmarks/budget_sweep.py --setup household --trials 300 --sweep budget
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
            row["plans_spending_whole_budget"] = float(whole[sel].mean()) if sel.any() else None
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
    return report


def draw(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [p for p in (("budget_sweep", "time_budget", "time budget T_T (s)", f"T_L = {FIXED_LOOK_AHEAD:g} s"),
                          ("look_ahead_sweep", "look_ahead", "look-ahead T_L (s)", f"T_T = {FIXED_BUDGET:g} s"))
              if report[p[0]]]
    fig, axes = plt.subplots(1, len(panels), figsize=(max(6.5, 5 * len(panels)), 3.6), sharey=True, squeeze=False)
    axes = axes[0]
    for ax, (key, x, xlabel, title) in zip(axes, panels):
        rows = report[key]
        xs = np.array([r[x] for r in rows])
        ys = np.array([r["success"] for r in rows])
        lo = ys - np.array([r["ci95"][0] for r in rows])
        hi = np.array([r["ci95"][1] for r in rows]) - ys
        ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=3)
        if key == "budget_sweep":
            ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate (95 % Wilson interval)")
    fig.suptitle(f"{report['setup']}: fixed pairs, {report['trials']} trials per point (the paper's Fig. 5 protocol)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setup", default="blocks_3_6")
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("results/bench/fig5"))
    ap.add_argument("--summary-only", action="store_true", help="only summarise the stored runs")
    ap.add_argument("--sweep", choices=("both", "budget", "look_ahead"), default="both")
    args = ap.parse_args()
    kinds = ("budget", "look_ahead") if args.sweep == "both" else (args.sweep,)
    if not args.summary_only:
        run_points(args.setup, args.trials, args.workers, args.out, kinds)
    report = summarise(args.setup, args.trials, args.out, kinds)
    Path("results/bench").mkdir(parents=True, exist_ok=True)
    Path(f"results/bench/fig5_{args.setup}.json").write_text(json.dumps(report, indent=1))
    draw(report, Path(f"docs/fig5_{args.setup}.png"))
    for key in ("budget_sweep", "look_ahead_sweep"):
        for r in report[key]:
            whole = r.get("plans_spending_whole_budget")
            print(f"T_L={r['look_ahead']:<4g} T_T={r['time_budget']:<5g} success {r['success']:.3f} "
                  f"[{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}]" + (f"  whole-budget plans {whole:.1%}" if whole is not None else ""))
    print("budgets, chi-square:", report.get("budget_chi2"), " look-aheads:", report.get("look_ahead_chi2"))
    for pr in report.get("budget_paired", []):
        print(f"  {pr['a']} vs {pr['b']}: {pr['difference']:+.3f} (McNemar p = {pr['mcnemar_p']:.3f}, n = {pr['n']})")


if __name__ == "__main__":
    main()
