"""The episode regime of one agent's runs: iterations per episode, charged time per iteration,
grasping time (median and p90), beside an earlier version's runs and the paper's grasping times.

Reads only parquet (trial and iteration tables of `dgbench run`); draws the grasping-time
distributions per setup as one PNG.

    python benchmarks/regime.py --results results --baseline results/archive/dgbench-0.2.0 \\
        --agent fixed_look_ahead=2_time_budget=1 --trials 500
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

SETUPS = ("blocks_3_6", "blocks_7_9", "household", "cluttered_household")
FRAME = 1.0 / 16.0
PAPER = Path(__file__).resolve().parents[2] / "shared" / "paper" / "table1.json"


def _stats(x) -> dict:
    x = np.asarray(x, dtype=float)
    if not len(x):
        return {"n": 0, "median": None, "p90": None}
    return {"n": int(len(x)), "median": float(np.median(x)), "p90": float(np.percentile(x, 90))}


def _columns(path: Path, columns=None) -> dict[str, np.ndarray]:
    t = pq.read_table(path, columns=columns)
    return {c: np.array(t.column(c).to_pylist(), dtype=object if c in ("outcome",) else None) for c in t.column_names}


def trials_of(folder: Path, setup: str, agent: str, trials: int | None) -> dict[str, np.ndarray] | None:
    path = folder / setup / f"{agent}.parquet"
    if not path.exists():
        return None
    t = _columns(path, ["trial_id", "success", "iterations", "grasp_time", "outcome"])
    keep = np.ones(len(t["trial_id"]), bool) if trials is None else t["trial_id"] < trials
    return {k: v[keep] for k, v in t.items()}


def regime(folder: Path, setup: str, agent: str, trials: int | None) -> dict | None:
    t = trials_of(folder, setup, agent, trials)
    if t is None:
        return None
    ok = t["success"].astype(bool)
    outcomes, counts = np.unique(t["outcome"].astype(str), return_counts=True)
    out = {
        "trials": int(len(ok)),
        "success": float(ok.mean()),
        "iterations_per_episode": _stats(t["iterations"]),
        "grasp_time": _stats(t["grasp_time"][ok].astype(float)),
        "outcomes": {str(k): int(v) for k, v in zip(outcomes, counts)},
    }
    ipath = folder / setup / f"{agent}.iterations.parquet"
    if ipath.exists():
        it = _columns(ipath, ["trial_id", "iteration", "sim_time", "charged", "plan_success", "plan_time",
                              "time_budget", "grasp_ok"])
        keep = np.isin(it["trial_id"], t["trial_id"])
        it = {k: v[keep] for k, v in it.items()}
        order = np.lexsort((it["iteration"], it["trial_id"]))
        it = {k: v[order] for k, v in it.items()}
        out["charged_per_iteration"] = _stats(it["charged"])
        frame = np.floor(it["sim_time"] / FRAME + 1e-9)
        same_trial = it["trial_id"][1:] == it["trial_id"][:-1]
        same = int(((frame[1:] == frame[:-1]) & same_trial).sum())
        out["iterations_in_previous_frame"] = float(same / max(int(same_trial.sum()), 1))
        planned = it["grasp_ok"].astype(bool)
        failed = ~it["plan_success"].astype(bool) & (it["plan_time"] >= it["time_budget"] - 1e-9)
        out["plans_spending_whole_budget"] = float(failed[planned].mean()) if planned.any() else None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=Path("results"))
    ap.add_argument("--baseline", type=Path, default=None, help="an earlier version's results folder")
    ap.add_argument("--agent", default="fixed_look_ahead=2_time_budget=1")
    ap.add_argument("--trials", type=int, default=None, help="only the first N trials of each run")
    ap.add_argument("--json", type=Path, default=Path("results/bench/regime.json"))
    ap.add_argument("--figure", type=Path, default=Path("docs/regime_grasp_time.png"))
    args = ap.parse_args()

    paper = {}
    if PAPER.exists():
        for r in json.loads(PAPER.read_text())["rows"]:
            if r["agent"] == "grid_search":
                paper[r["setup"]] = {"mean": r["grasp_time_mean_s"], "std": r["grasp_time_std_s"]}
    report = {"agent": args.agent, "trials": args.trials, "setups": {}}
    for s in SETUPS:
        report["setups"][s] = {
            "this": regime(args.results, s, args.agent, args.trials),
            "baseline": regime(args.baseline, s, args.agent, args.trials) if args.baseline else None,
            "paper_grid_search_grasp_time": paper.get(s),
        }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=1))

    def ms(d, key, scale=1.0, unit=""):
        if not d or key not in d or d[key]["median"] is None:
            return "-"
        return f"{d[key]['median'] * scale:.3g} / {d[key]['p90'] * scale:.3g}{unit}"

    print(f"{'setup':22} {'success':>8} {'iterations (base)':>24} {'charged/it ms (base)':>26} {'grasp s (base)':>26} paper")
    for s, r in report["setups"].items():
        a, b = r["this"], r["baseline"]
        if a is None:
            print(f"{s:22} (no run)")
            continue
        pp = r["paper_grid_search_grasp_time"]
        print(f"{s:22} {a['success']:8.3f} {ms(a, 'iterations_per_episode'):>11} ({ms(b, 'iterations_per_episode')}) "
              f"{ms(a, 'charged_per_iteration', 1e3):>12} ({ms(b, 'charged_per_iteration', 1e3)}) "
              f"{ms(a, 'grasp_time'):>12} ({ms(b, 'grasp_time')}) "
              f"{pp['mean']:.1f} ± {pp['std']:.1f}" if pp else "")
    _figure(args, report)
    print(f"written {args.json} and {args.figure}")


def _figure(args, report) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SETUPS), figsize=(14, 3.2), sharey=True)
    for ax, s in zip(axes, SETUPS):
        for folder, label in ((args.results, "this version"), (args.baseline, args.baseline.name if args.baseline else "")):
            if folder is None or not (folder / s / f"{args.agent}.parquet").exists():
                continue
            t = trials_of(folder, s, args.agent, args.trials)
            g = t["grasp_time"][t["success"].astype(bool)].astype(float)
            ax.hist(g, bins=np.linspace(0, 40, 41), alpha=0.5, density=True, label=f"{label} (n={len(g)})")
        pp = report["setups"][s]["paper_grid_search_grasp_time"]
        if pp:
            ax.axvline(pp["mean"], color="k", ls="--", lw=1, label="paper's grid search, mean")
        ax.set_title(s)
        ax.set_xlabel("grasping time (s)")
    axes[0].set_ylabel("density")
    axes[-1].legend(fontsize=7)
    fig.suptitle(f"{args.agent}: grasping time of successful trials")
    fig.tight_layout()
    args.figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure, dpi=80)


if __name__ == "__main__":
    main()
