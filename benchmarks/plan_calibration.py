"""Whole-plan calibration: a Python BiRRT written the paper's way against dgbench's charged planner.

The ``paper`` cost profile charges each collision check a constant calibrated on the
reference check (:mod:`dgbench.calibration.reference`). Whether that holds for whole plans is a
separate question: dgbench's planner (OMPL's RRTConnect, endpoint-first bisection edge checks,
remembered vertices, greedy shortcutting) may need more or fewer checks than a plain Python
BiRRT, and the reference pays Python's own overhead between checks. This benchmark answers it
on planning problems taken from real episodes.

1. Collect. Episodes of ``fixed`` (look_ahead=2, time_budget=1) on the first ``--trials``
   trials of each setup (default blocks_3_6 and cluttered_household), each in a child forked
   and seeded like the runner's (``seed_ompl`` first), record the arguments of every
   ``dgbench.pipeline.metered_tools.plan_charged`` call (start, goal, the planning scene's perceived
   inflated obstacles) by a monkeypatch inside the child; up to ``--per-trial`` of them, evenly
   spaced over the episode's calls, are kept. Calls whose start was invalid in the episode are
   counted and dropped. The problems go to ``results/bench/plan_calibration_problems.npz``
   (small), which later runs reuse.
2. Evaluate, on every problem: the reference BiRRT (plain Python over the reference check,
   0.05 rad edges, 0.5 rad extension, RRTConnect's connect) with a 4 s wall-clock budget; and
   dgbench's planner (``motion_planner.plan`` on a ``PlanningScene`` with those obstacles,
   ``budget_checks = int(4 s / paper check)``) charged ``checks x paper check``. Each problem's
   figures are appended to a cache (``--cache``, default dgbench-plan-calibration/ in the temporary folder) as
   soon as it is done, so a killed run loses at most one problem; the same command resumes.
   ``--shard i/n`` evaluates every n-th problem from the i-th (into its own cache file), and
   ``--merge`` only summarises what the caches hold. ``--budget-clock cpu`` reads the
   reference's budget on its thread's CPU time instead of the wall clock (on a loaded machine
   a wall-clock budget times out plans that an idle one would finish).
3. Report, per setup and overall: median and p90 of the time (failures count as the 4 s
   budget), success within 1 s and 4 s, the share solved within 0.05/0.25/1/4 s, and the median
   per-problem ratio reference / dgbench on the problems both solve; to
   ``results/bench/plan_calibration.json`` and a table.

    python benchmarks/plan_calibration.py                 # collect (once), evaluate, report
    python benchmarks/plan_calibration.py --shard 0/2 &   # or in two shards ...
    python benchmarks/plan_calibration.py --shard 1/2
    python benchmarks/plan_calibration.py --merge         # ... then the report
    python benchmarks/plan_calibration.py --budget-clock cpu --cache plan-calibration-cpu \
        --json results/bench/plan_calibration_cpu_budget.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from forking import forked  # benchmarks/forking.py, beside this script

BUDGET = 4.0  # s, both planners
SETUPS = ("blocks_3_6", "cluttered_household")
PROBLEMS = Path("results/bench/plan_calibration_problems.npz")
OUT = Path("results/bench/plan_calibration.json")
CACHE = Path(tempfile.gettempdir()) / "dgbench-plan-calibration"
THRESHOLDS = (0.05, 0.25, 1.0, 4.0)
CHECK_SAMPLE = 200  # per problem: reference check timings kept (evenly spaced) for the pooled distribution
SHAPES = ("box", "cylinder", "trapezoid")


def paper_check_seconds() -> float:
    from dgbench.pipeline.clock import PROFILES

    return PROFILES["paper"].collision_check


# --------------------------------------------------------------------------- collection


def _forked(fn, *args):
    return forked(fn, *args)


def _episode_problems(setup: str, trial, agent, label: str, grasps, prebuilt, per_trial: int) -> dict:
    """In a forked child: one episode, recording plan_charged's arguments."""
    from dgbench.pipeline import episode
    from dgbench.pipeline import metered_tools as tools
    from dgbench.pipeline.motion_planner import seed_ompl
    from dgbench.seeding import derive_seed

    seed_ompl(derive_seed(trial.seed, "planner"))
    calls = []
    original = tools.plan_charged

    def recording(clock, scene, start, goal, budget):
        result, charged = original(clock, scene, start, goal, budget)
        calls.append((np.array(start, dtype=float), np.array(goal, dtype=float), tuple(scene.obstacles), result.status))
        return result, charged

    tools.plan_charged = recording
    episode.plan_charged = recording  # the episode imported the name
    kwargs = {} if prebuilt is None else {"prebuilt": prebuilt}
    result = episode.run_episode(setup, trial, agent, label, grasps, **kwargs)
    valid = [c for c in calls if c[3] != "start_invalid"]
    keep = sorted({int(round(x)) for x in np.linspace(0, len(valid) - 1, min(per_trial, len(valid)))}) if valid else []
    return {"problems": [valid[k][:3] for k in keep], "calls": len(calls), "start_invalid": len(calls) - len(valid),
            "outcome": result.trial.outcome, "cost": getattr(episode.EpisodeConfig().cost, "name", "?")}


def collect(setups, trials: int, per_trial: int, path: Path, console) -> dict:
    from dgbench.collision.planning_scene import warm_up
    from dgbench.plugins import prepare_agent
    from dgbench.scenario.grasps import load_grasps
    from dgbench.scenario.suites import load_setup
    from dgbench.sim.assets import robot_urdf

    spec = prepare_agent("fixed", {"look_ahead": 2, "time_budget": 1})
    agent, grasps = spec.build(), load_grasps()
    robot_urdf()
    warm_up()
    try:
        from dgbench.pipeline.episode import Prebuilt

        prebuilt = Prebuilt.build()
    except ImportError:
        prebuilt = None
    rows, info = [], {"setups": {}, "agent": spec.label, "trials_per_setup": trials, "per_trial": per_trial}
    t0 = time.perf_counter()
    for setup in setups:
        counts = {"episodes": 0, "errors": [], "plan_calls": 0, "start_invalid": 0, "kept": 0, "outcomes": {}}
        for trial in load_setup(setup).trials[:trials]:
            status, value = _forked(_episode_problems, setup, trial, agent, spec.label, grasps[trial.object], prebuilt,
                                    per_trial)
            counts["episodes"] += 1
            if status != "ok":
                counts["errors"].append(f"trial {trial.trial_id}: {value}")
                continue
            counts["plan_calls"] += value["calls"]
            counts["start_invalid"] += value["start_invalid"]
            counts["kept"] += len(value["problems"])
            counts["outcomes"][value["outcome"]] = counts["outcomes"].get(value["outcome"], 0) + 1
            info["episode_cost_profile"] = value["cost"]
            rows += [(setup, trial.trial_id, *pr) for pr in value["problems"]]
            console.print(f"  {setup} trial {trial.trial_id}: {value['calls']} plan calls "
                          f"({value['start_invalid']} with an invalid start), kept {len(value['problems'])}; {value['outcome']}")
        info["setups"][setup] = counts
    info["collect_seconds"] = time.perf_counter() - t0
    save_problems(path, rows, info)
    return info


def save_problems(path: Path, rows, info: dict) -> None:
    """Problems as flat arrays: obstacles of problem i are rows offsets[i]:offsets[i+1]."""
    obstacles = [o for r in rows for o in r[4]]
    offsets = np.cumsum([0] + [len(r[4]) for r in rows])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(
        tmp,
        setup=np.array([r[0] for r in rows]), trial=np.array([r[1] for r in rows], dtype=np.int32),
        start=np.array([r[2] for r in rows]).reshape(-1, 6), goal=np.array([r[3] for r in rows]).reshape(-1, 6),
        offsets=offsets, shape=np.array([SHAPES.index(o.shape) for o in obstacles], dtype=np.int8),
        position=np.array([o.position for o in obstacles]).reshape(-1, 3),
        orientation=np.array([o.orientation for o in obstacles]).reshape(-1, 4),
        size=np.array([o.size for o in obstacles]).reshape(-1, 3),
        narrow_width=np.array([o.narrow_width for o in obstacles]), info=np.array(json.dumps(info)),
    )
    os.replace(tmp, path)


def load_problems(path: Path) -> tuple[list[dict], dict]:
    from dgbench.scenario.obstacle import Obstacle

    with np.load(path) as z:
        d = {k: z[k] for k in z.files}
    obstacles = [Obstacle(SHAPES[s], tuple(map(float, p)), tuple(map(float, q)), tuple(map(float, sz)), float(w))
                 for s, p, q, sz, w in zip(d["shape"], d["position"], d["orientation"], d["size"], d["narrow_width"])]
    off = d["offsets"]
    problems = [{"index": i, "setup": str(d["setup"][i]), "trial": int(d["trial"][i]), "start": d["start"][i],
                 "goal": d["goal"][i], "obstacles": tuple(obstacles[off[i]:off[i + 1]])} for i in range(len(d["start"]))]
    return problems, json.loads(str(d["info"]))


# --------------------------------------------------------------------------- evaluation


def evaluate(problems, cache_file: Path, console, budget_clock: str = "wall") -> None:
    """Both planners on each problem not yet in any cache file; one JSON line per problem."""
    from dgbench.calibration.reference import ReferenceChecker, birrt
    from dgbench.collision.planning_scene import PlanningScene
    from dgbench.pipeline.motion_planner import plan, seed_ompl

    done = {row["index"] for row in read_cache(cache_file.parent)}
    todo = [pr for pr in problems if pr["index"] not in done]
    if not todo:
        return
    check = paper_check_seconds()
    budget_checks = int(BUDGET / check)
    seed_ompl(20260101 + todo[0]["index"])  # this process plans only here; seeded first, once
    cache_file.parent.mkdir(parents=True, exist_ok=True)
    with ReferenceChecker(record=True) as ref, PlanningScene() as scene, open(cache_file, "a") as out:
        for k, pr in enumerate(todo):
            ref.set_obstacles(pr["obstacles"])
            ref.records.clear()
            c0 = time.thread_time()
            r = birrt(ref, pr["start"], pr["goal"], BUDGET, seed=pr["index"],
                      timer=time.thread_time if budget_clock == "cpu" else time.perf_counter)
            ref_cpu = time.thread_time() - c0
            times = np.array([t for t, _, _ in ref.records])
            cpu = np.array([c for _, c, _ in ref.records])
            free = np.array([f for _, _, f in ref.records], dtype=bool)
            pick = np.unique(np.linspace(0, len(times) - 1, min(CHECK_SAMPLE, len(times))).round().astype(int)) \
                if len(times) else np.zeros(0, int)
            scene.set_obstacles(pr["obstacles"])
            d = plan(scene, pr["start"], pr["goal"], budget_checks=budget_checks)
            row = {
                "index": pr["index"], "setup": pr["setup"], "trial": pr["trial"], "obstacles": len(pr["obstacles"]),
                "ref_success": r.success, "ref_status": r.status, "ref_seconds": r.wall_seconds, "ref_checks": r.checks,
                "ref_check_seconds": float(times.sum()), "ref_cpu_seconds": ref_cpu, "ref_check_cpu_seconds": float(cpu.sum()),
                "ref_vertices": r.vertices,
                "ref_path_vertices": 0 if r.path is None else len(r.path),
                "ref_sample_us": [round(float(t) * 1e6, 1) for t in times[pick]],
                "ref_sample_cpu_us": [round(float(c) * 1e6, 1) for c in cpu[pick]],
                "ref_sample_free": [bool(f) for f in free[pick]], "ref_sample_weight": len(times) / max(len(pick), 1),
                "dg_success": d.success, "dg_status": d.status, "dg_checks": d.checks, "dg_planner_checks": d.planner_checks,
                "dg_charged": d.checks * check, "dg_charged_to_path": d.planner_checks * check,
                "dg_wall": d.wall_seconds, "check_constant": check, "load": os.getloadavg()[0], "budget_clock": budget_clock,
            }
            out.write(json.dumps(row) + "\n")
            out.flush()
            console.print(f"  [{k + 1}/{len(todo)}] #{pr['index']} {pr['setup']}: reference "
                          f"{'ok' if r.success else r.status} {r.wall_seconds:.3f} s ({r.checks} checks), dgbench "
                          f"{'ok' if d.success else d.status} {d.checks} checks = {d.checks * check:.3f} s charged")


def read_cache(folder: Path) -> list[dict]:
    rows = {}
    for f in sorted(folder.glob("evaluations*.jsonl")) if folder.exists() else []:
        for line in f.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:  # a line cut by a kill
                continue
            rows[row["index"]] = row
    return [rows[k] for k in sorted(rows)]


# --------------------------------------------------------------------------- report


def _weighted_percentiles(values, weights, qs) -> list[float]:
    v, w = np.asarray(values, float), np.asarray(weights, float)
    if v.size == 0:
        return [math.nan] * len(qs)
    o = np.argsort(v)
    v, w = v[o], w[o]
    c = (np.cumsum(w) - 0.5 * w) / w.sum()
    return [float(np.interp(q / 100, c, v)) for q in qs]


def _planner_stats(times, success) -> dict:
    t = np.where(success, times, BUDGET)  # a failure counts as the whole budget
    out = {"n": int(len(t)), "median_s": float(np.median(t)) if len(t) else math.nan,
           "p90_s": float(np.percentile(t, 90)) if len(t) else math.nan,
           "median_solved_s": float(np.median(np.asarray(times)[success])) if np.any(success) else math.nan}
    for th in THRESHOLDS:
        out[f"solved_within_{th:g}s"] = float(np.mean(success & (np.asarray(times) <= th))) if len(t) else math.nan
    return out


def summarise(rows: list[dict]) -> dict:
    def block(rs):
        if not rs:
            return {}
        ref_t = np.array([r["ref_seconds"] for r in rs])
        ref_cpu = np.array([r["ref_cpu_seconds"] for r in rs])
        ref_ok = np.array([r["ref_success"] for r in rs])
        dg_t = np.array([r["dg_charged"] for r in rs])
        dg_path = np.array([r["dg_charged_to_path"] for r in rs])
        dg_ok = np.array([r["dg_success"] for r in rs])
        both = ref_ok & dg_ok
        ratio = ref_t[both] / np.maximum(dg_t[both], 1e-12)
        ratio_path = ref_t[both] / np.maximum(dg_path[both], 1e-12)
        checks_ratio = np.array([r["ref_checks"] for r in rs])[both] / np.maximum(
            np.array([r["dg_planner_checks"] for r in rs])[both], 1)
        per_check = np.array([r["ref_seconds"] / max(r["ref_checks"], 1) for r in rs])
        check_share = np.array([r["ref_check_seconds"] / max(r["ref_seconds"], 1e-12) for r in rs])
        return {
            "problems": len(rs),
            "reference": _planner_stats(ref_t, ref_ok),
            "reference_cpu": _planner_stats(ref_cpu, ref_ok),
            "dgbench_charged": _planner_stats(dg_t, dg_ok),
            "dgbench_charged_to_first_path": _planner_stats(dg_path, dg_ok),
            "both_solved": int(both.sum()),
            "median_ratio_reference_over_charged": float(np.median(ratio)) if both.any() else math.nan,
            "median_ratio_reference_over_charged_to_first_path": float(np.median(ratio_path)) if both.any() else math.nan,
            "median_ratio_reference_cpu_over_charged": float(np.median(ref_cpu[both] / np.maximum(dg_t[both], 1e-12)))
            if both.any() else math.nan,
            "median_ratio_reference_checks_over_dgbench_checks_to_path": float(np.median(checks_ratio)) if both.any() else math.nan,
            "reference_median_checks": float(np.median([r["ref_checks"] for r in rs])),
            "dgbench_median_checks": float(np.median([r["dg_checks"] for r in rs])),
            "dgbench_median_checks_to_path": float(np.median([r["dg_planner_checks"] for r in rs])),
            "reference_median_wall_per_check_s": float(np.median(per_check)),
            "reference_median_share_of_time_in_checks": float(np.median(check_share)),
            "dgbench_median_wall_s": float(np.median([r["dg_wall"] for r in rs])),
        }

    setups = sorted({r["setup"] for r in rows})
    def checks(rs):
        """The reference check's wall and CPU time per configuration the reference BiRRT checked
        (each problem's evenly spaced sample weighted by its number of checks)."""
        v = np.array([x for r in rs for x in r["ref_sample_us"]])
        cv = np.array([x for r in rs for x in r["ref_sample_cpu_us"]])
        f = np.array([x for r in rs for x in r["ref_sample_free"]], dtype=bool)
        w = np.array([r["ref_sample_weight"] for r in rs for _ in r["ref_sample_us"]])

        def dist(mask):
            p10, p50, p90 = _weighted_percentiles(v[mask], w[mask], (10, 50, 90))
            c10, c50, c90 = _weighted_percentiles(cv[mask], w[mask], (10, 50, 90))
            return {"median_us": p50, "p10_us": p10, "p90_us": p90, "cpu_median_us": c50, "cpu_p10_us": c10,
                    "cpu_p90_us": c90, "checks": float(w[mask].sum())}

        return {"all": dist(np.ones(len(v), bool)), "free": dist(f), "colliding": dist(~f)}

    return {
        "overall": block(rows), "per_setup": {s: block([r for r in rows if r["setup"] == s]) for s in setups},
        "reference_check_us": checks(rows),
        "reference_check_us_per_setup": {s: checks([r for r in rows if r["setup"] == s]) for s in setups},
        "reference_check_cpu_median_us_by_obstacles": {
            int(n): checks([r for r in rows if r["obstacles"] == n])["all"]["cpu_median_us"]
            for n in sorted({r["obstacles"] for r in rows})},
        "start_invalid_for_reference": int(sum(r["ref_status"] == "start_invalid" for r in rows)),
        "goal_invalid_for_reference": int(sum(r["ref_status"] == "goal_invalid" for r in rows)),
        "dgbench_status": {s: sum(r["dg_status"] == s for r in rows) for s in sorted({r["dg_status"] for r in rows})},
        "check_constant_s": rows[0]["check_constant"] if rows else math.nan,
        "load_average_median": float(np.median([r["load"] for r in rows])) if rows else math.nan,
    }


def table(summary: dict):
    from rich.table import Table

    t = Table(title=f"whole plans, {BUDGET:g} s budget: reference BiRRT wall time vs dgbench's charged time "
                    f"(checks x {summary['check_constant_s'] * 1e6:.0f} µs)")
    t.add_column("")
    blocks = [("overall", summary["overall"])] + list(summary["per_setup"].items())
    for name, b in blocks:
        t.add_column(f"{name} ({b['problems']})", justify="right")

    def row(label, get, fmt):
        t.add_row(label, *[fmt.format(get(b)) for _, b in blocks])

    for key, label in (("reference", "reference (wall)"), ("reference_cpu", "reference (CPU)"),
                       ("dgbench_charged", "dgbench charged"),
                       ("dgbench_charged_to_first_path", "dgbench charged to 1st path")):
        row(f"{label}: median s", lambda b, k=key: b[k]["median_s"], "{:.3f}")
        row(f"{label}: p90 s", lambda b, k=key: b[k]["p90_s"], "{:.3f}")
        for th in THRESHOLDS:
            row(f"{label}: solved ≤ {th:g} s", lambda b, k=key, th=th: b[k][f"solved_within_{th:g}s"], "{:.1%}")
    row("median ratio ref / charged (both solved)", lambda b: b["median_ratio_reference_over_charged"], "{:.2f}")
    row("median ratio ref CPU / charged", lambda b: b["median_ratio_reference_cpu_over_charged"], "{:.2f}")
    row("median ratio ref / charged to 1st path", lambda b: b["median_ratio_reference_over_charged_to_first_path"], "{:.2f}")
    row("median ratio of checks to a path (ref/dg)", lambda b: b["median_ratio_reference_checks_over_dgbench_checks_to_path"], "{:.2f}")
    row("median checks: reference", lambda b: b["reference_median_checks"], "{:.0f}")
    row("median checks: dgbench (to path)", lambda b: b["dgbench_median_checks_to_path"], "{:.0f}")
    row("median checks: dgbench (charged)", lambda b: b["dgbench_median_checks"], "{:.0f}")
    row("reference: median wall per check µs", lambda b: b["reference_median_wall_per_check_s"] * 1e6, "{:.0f}")
    row("reference: share of time in checks", lambda b: b["reference_median_share_of_time_in_checks"], "{:.0%}")
    return t


def main() -> None:
    from rich.console import Console

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--setups", default=",".join(SETUPS))
    ap.add_argument("--trials", type=int, default=20, help="first trials per setup to collect from")
    ap.add_argument("--per-trial", type=int, default=8, help="problems kept per episode")
    ap.add_argument("--problems", type=Path, default=PROBLEMS)
    ap.add_argument("--recollect", action="store_true", help="collect again even if the problems file exists")
    ap.add_argument("--cache", type=Path, default=CACHE, help="folder of the per-problem results (resumable)")
    ap.add_argument("--shard", default="0/1", help="i/n: evaluate problems i, i+n, i+2n, ...")
    ap.add_argument("--limit", type=int, default=None, help="evaluate only the first N problems (a quick look)")
    ap.add_argument("--merge", action="store_true", help="only summarise the cached results")
    ap.add_argument("--budget-clock", choices=("wall", "cpu"), default="wall",
                    help="the reference BiRRT's 4 s budget in wall time, or in its thread's CPU time (what an idle "
                         "machine would give it; for a loaded one). Use a separate --cache for each")
    ap.add_argument("--json", type=Path, default=OUT)
    args = ap.parse_args()
    console = Console()
    if not args.merge:
        if args.recollect or not args.problems.exists():
            console.print(f"collecting planning problems from episodes into {args.problems}")
            collect(args.setups.split(","), args.trials, args.per_trial, args.problems, console)
        problems, _ = load_problems(args.problems)
        i, n = (int(x) for x in args.shard.split("/"))
        mine = [pr for pr in problems[: args.limit] if pr["index"] % n == i]
        console.print(f"evaluating {len(mine)} of {len(problems)} problems (shard {i}/{n}), cache {args.cache}")
        evaluate(mine, args.cache / f"evaluations.{i}of{n}.jsonl", console, args.budget_clock)
    problems, info = load_problems(args.problems)
    rows = read_cache(args.cache)
    known = {pr["index"] for pr in problems}
    rows = [r for r in rows if r["index"] in known]
    clocks = sorted({r.get("budget_clock", "wall") for r in rows})
    if len(clocks) > 1:
        raise SystemExit(f"{args.cache} mixes reference budgets on {clocks}; use one cache per --budget-clock")
    summary = summarise(rows)
    report = {"command": " ".join(sys.argv), "budget_s": BUDGET, "reference_budget_clock": clocks[0] if clocks else None, "problems_file": str(args.problems),
              "problems_total": len(problems), "evaluated": len(rows), "collection": info, "summary": summary,
              "cache": str(args.cache)}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=1) + "\n")
    if rows:
        console.print(table(summary))
        c = summary["reference_check_us"]
        console.print(f"reference check over the configurations the reference BiRRT checked: wall median "
                      f"{c['all']['median_us']:.0f} µs [{c['all']['p10_us']:.0f}-{c['all']['p90_us']:.0f}] (free "
                      f"{c['free']['median_us']:.0f}, colliding {c['colliding']['median_us']:.0f}); CPU median "
                      f"{c['all']['cpu_median_us']:.0f} µs [{c['all']['cpu_p10_us']:.0f}-{c['all']['cpu_p90_us']:.0f}] (free "
                      f"{c['free']['cpu_median_us']:.0f}, colliding {c['colliding']['cpu_median_us']:.0f}); "
                      f"load average {summary['load_average_median']:.2f}")
    console.print(f"{len(rows)} of {len(problems)} problems evaluated; figures written to {args.json}")


if __name__ == "__main__":
    main()
