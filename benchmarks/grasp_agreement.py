"""Grasp agreement: the fast grasp model against the full-physics grasp, on real grasps.

Grasp executions are drawn from real episodes: the benchmark runs frozen trials (each in a
child forked and seeded exactly like the runner's: OMPL seeded first from the trial's
"planner" seed) with the fixed agent, and hooks the episode's grasp trigger
(`Episode._execute_grasp`). At each of the first `--max-triggers` triggers of an episode it
forks a child from that very state, which runs `execute_grasp(..., model="fast")` (once per
`--variant`, each from the same state), while the episode itself goes on with today's
full-physics grasp (the episode's own `_execute_grasp`, unchanged), timed the same way. The
full model is deterministic, so the episode's own grasp *is* the full model's execution from
that state; a second child running it again would give the same steps.

Each grasp is appended to ``<out>.jsonl`` as soon as it is decided (a kill loses nothing; the
same command resumes, skipping the episodes already done; shards may share one log), and the
summary is rewritten to ``<out>.json`` after each episode: agreement k/n with a Wilson 95 %
interval (all triggers, first triggers only, per setup), the disagreements by object and kind,
knock-overs under each model, the grasp-time difference where both succeed, and the compute
per grasp under each model: CPU seconds of the grasp in its own process (`process_time`, so
other load on the machine counts less than in wall time; the fast child also pays its
copy-on-write page faults), their ratio of sums and the median per-grasp ratio, and the fast
model's physics steps by solver iteration count.

Episodes run under `--time-cap` (12 s of simulated time by default): grasps come early (the
median trigger is at 1.4 s), and the rare long episodes that never trigger would dominate the
wall time; the grasps drawn are still those of real episodes, early or late.

The measurement of benchmark 0.3.0 (the fast model as committed with it; the stepped episode
with kinematic transport), three shards sharing one log, run from a checkout of the code at
33e859a plus this session's files (so that work in progress elsewhere in the tree does not
enter it), on the 2-core development machine shared with other work (load 4-6):

    V='--variant {} --variant {"model":"full","GRASP_SOLVER_ITERATIONS":199}
       --variant {"FAST_SOLVER_ITERATIONS":30,"CONTROL_EVERY":2}'
    python benchmarks/grasp_agreement.py --trials blocks_3_6=600:880 $V
    python benchmarks/grasp_agreement.py --trials household=200:300 \
        --trials cluttered_household=100:200 --trials blocks_3_6=880:1000 $V
    python benchmarks/grasp_agreement.py --trials cluttered_household=200:240 $V  # to pass 500

The first variant is the fast model; the second the full model at 199 solver iterations
instead of 200, its noise floor (how often a negligible change of the physics changes a
grasp's outcome); the third the cheaper approach rejected in tuning, on the same grasps. The
trials the fast model was tuned on (blocks_3_6 0-310, household 0-200) are left out.

Result (640 episodes, 512 grasp executions, 486 of them first triggers; objects: mug 90,
potted_meat_can 85, sugar_box 84, cracker_box 71, bleach_cleanser 66, mustard_bottle 61,
tomato_soup_can 55; outcomes under the full model: 344 success, 57 failed, 49 knocked_over,
62 collision):

| model | agreement with full | Wilson 95 % | first triggers | CPU s / grasp | full / it |
|---|---|---|---|---|---|
| full (0.2.0 grasp) | - | - | - | 0.596 | 1.00 |
| fast (committed) | 509/512 = 99.4 % | 98.3-99.8 % | 483/486, 98.2-99.8 % | 0.518 | 1.15 (median 1.13) |
| full at 199 iterations (noise floor) | 470/512 = 91.8 % | 89.1-93.9 % | 444/486 | 0.596 | 1.00 |
| fast, 30 iterations and control every 2nd step before the first touch | 481/512 = 93.9 % | 91.5-95.7 % | 456/486 | 0.474 | 1.26 |

The per-grasp records are committed as results/bench/grasp_agreement.jsonl.gz (gunzip it
beside the summary to resume or re-summarise with --report). The fast model's three
disagreements are all bleach_cleanser grasps that the full model lets
slip out after 60 % of the lift (failed -> success); knock-overs: 49 under each model; where
both succeed (344) the grasp times are equal (the 3 cm crossing comes before the attach);
per full outcome the CPU s per grasp (full / fast): success 0.711 / 0.597, failed 0.517 /
0.516, knocked_over 0.295 / 0.312, collision 0.269 / 0.249; physics steps per grasp 623 /
562, all at 200 solver iterations. The noise floor says why no cheaper physics passes the
97 % criterion: one solver iteration fewer changes 8 % of the outcomes (the heavy, tall
bleach bottle and the mug most), so a model can agree beyond it only by being the full
model's physics wherever contact decides the outcome, and it saves only what comes after.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

from forking import forked  # benchmarks/forking.py, beside this script

OUTCOMES = ("success", "failed", "knocked_over", "collision")


def wilson(k: int, n: int) -> tuple[float, float]:
    """The scorer's Wilson interval; (0, 1) for no grasps."""
    from dgbench.results.score import wilson_interval

    return (0.0, 1.0) if n == 0 else wilson_interval(k, n)


# ------------------------------------------------------------------ inside the episode's process


def _fast_child(ep, variant: dict) -> dict:
    from dgbench.pipeline import grasping

    variant = dict(variant)
    model = variant.pop("model", "fast")  # {"model": "full", ...}: the full model, perturbed (its noise floor)
    for name, value in variant.items():
        if not hasattr(grasping, name):
            raise AttributeError(f"grasping has no constant {name}")
        setattr(grasping, name, value)
    levels: dict[int, int] = {}  # for the record: physics steps at each solver iteration count
    solver_set, world_step = grasping._Solver.set, type(ep.world).step

    def counted_set(self, n):
        solver_set(self, n)
        counted_set.n = n

    def counted_step(self, n=1):
        levels[counted_set.n] = levels.get(counted_set.n, 0) + n
        world_step(self, n)

    counted_set.n = None
    grasping._Solver.set = counted_set
    type(ep.world).step = counted_step
    t_cpu, t_wall = time.process_time(), time.perf_counter()
    if hasattr(ep, "transport"):  # as the episode's own grasp begins (0.3.0: kinematic transport ends)
        ep.transport.go_dynamic(ep.motion)
    out = grasping.execute_grasp(ep.world, ep.robot, ep.gp.local[ep._aim.index], ep._estimated_pose,
                                 ep._observe_frame, model=model)
    cpu, wall = time.process_time() - t_cpu, time.perf_counter() - t_wall
    return {"outcome": out.outcome, "grasp_time": out.grasp_time, "steps": out.steps, "cpu": cpu, "wall": wall,
            "steps_by_solver_iterations": {str(k): v for k, v in sorted(levels.items(), key=lambda kv: str(kv[0]))}}


def _install_hook(setup: str, trial, variants: list[dict], max_triggers: int, log_path: str) -> None:
    from dgbench.pipeline import episode as episode_module

    original = episode_module.Episode._execute_grasp
    End = episode_module._End
    state = {"k": 0}

    def hooked(self):
        k = state["k"]
        state["k"] += 1
        if k >= max_triggers:
            return original(self)
        rec = {"setup": setup, "trial_id": trial.trial_id, "object": trial.object, "trigger": k,
               "t_trigger": self.world.time, "aim": self._aim.index}
        rec["fast"] = []
        for v in variants:
            status, value = forked(_fast_child, self, v)
            rec["fast"].append(value if status == "ok" else {"outcome": "error", "error": value})
        t_cpu, t_wall = time.process_time(), time.perf_counter()
        steps0 = self.world.steps
        outcome, raised = "failed", None
        try:
            original(self)
        except End as e:
            outcome, raised = e.outcome, e
        rec["full"] = {"outcome": outcome, "grasp_time": self.grasp_time if outcome == "success" else None,
                       "steps": self.world.steps - steps0, "cpu": time.process_time() - t_cpu,
                       "wall": time.perf_counter() - t_wall}
        _append(log_path, rec)
        if raised is not None:
            raise raised

    episode_module.Episode._execute_grasp = hooked


def _append(path: str, rec: dict) -> None:
    line = (json.dumps(rec) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line)
    finally:
        os.close(fd)


def _episode_child(setup, trial, agent, label, grasps, prebuilt, variants, max_triggers, log_path, time_cap) -> dict:
    from dgbench.pipeline.episode import EpisodeConfig, run_episode
    from dgbench.pipeline.motion_planner import seed_ompl
    from dgbench.seeding import derive_seed

    seed_ompl(derive_seed(trial.seed, "planner"))
    _install_hook(setup, trial, variants, max_triggers, log_path)
    t0 = time.process_time()
    result = run_episode(setup, trial, agent, label, grasps[trial.object], EpisodeConfig(time_cap=time_cap),
                         prebuilt=prebuilt)
    return {"outcome": result.trial.outcome, "cpu": time.process_time() - t0, "episode_time": result.trial.episode_time}


# ------------------------------------------------------------------ the driver


def _read(log_path: Path) -> tuple[list[dict], set]:
    grasps, done, seen = [], set(), set()
    if not log_path.exists():
        return grasps, done
    for line in log_path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:  # a line cut by a kill
            continue
        if rec.get("episode_done"):
            done.add((rec["setup"], rec["trial_id"]))
            continue
        key = (rec["setup"], rec["trial_id"], rec["trigger"])
        if key not in seen:
            seen.add(key)
            grasps.append(rec)
    return grasps, done


def summarise(grasps: list[dict], variant_index: int = 0) -> dict:
    rows = [g for g in grasps if len(g["fast"]) > variant_index and g["fast"][variant_index].get("outcome") != "error"]
    n = len(rows)
    agree = sum(g["full"]["outcome"] == g["fast"][variant_index]["outcome"] for g in rows)
    first = [g for g in rows if g["trigger"] == 0]
    agree_first = sum(g["full"]["outcome"] == g["fast"][variant_index]["outcome"] for g in first)
    kinds = Counter()
    by_object = defaultdict(Counter)
    confusion = Counter()
    dt = []
    for g in rows:
        a, b = g["full"]["outcome"], g["fast"][variant_index]["outcome"]
        confusion[f"{a} -> {b}"] += 1
        if a != b:
            kinds[f"{a} -> {b}"] += 1
            by_object[g["object"]][f"{a} -> {b}"] += 1
        if a == b == "success":
            dt.append(g["fast"][variant_index]["grasp_time"] - g["full"]["grasp_time"])
    cpu_full = sum(g["full"]["cpu"] for g in rows)
    cpu_fast = sum(g["fast"][variant_index]["cpu"] for g in rows)
    ratios = sorted(g["full"]["cpu"] / g["fast"][variant_index]["cpu"] for g in rows if g["fast"][variant_index]["cpu"] > 0)
    by_outcome = {}
    for o in OUTCOMES:
        sel = [g for g in rows if g["full"]["outcome"] == o]
        if sel:
            by_outcome[o] = {"n": len(sel), "full": sum(g["full"]["cpu"] for g in sel) / len(sel),
                             "fast": sum(g["fast"][variant_index]["cpu"] for g in sel) / len(sel)}
    levels = Counter()
    for g in rows:
        levels.update(g["fast"][variant_index].get("steps_by_solver_iterations", {}))
    per_setup = {}
    for setup in sorted({g["setup"] for g in rows}):
        sel = [g for g in rows if g["setup"] == setup]
        k = sum(g["full"]["outcome"] == g["fast"][variant_index]["outcome"] for g in sel)
        per_setup[setup] = {"k": k, "n": len(sel), "wilson95": wilson(k, len(sel))}
    steps_full = sum(g["full"]["steps"] for g in rows)
    steps_fast = sum(g["fast"][variant_index]["steps"] for g in rows)
    objects = Counter(g["object"] for g in rows)
    dt_sorted = sorted(abs(x) for x in dt)
    return {
        "grasps": n,
        "episodes": len({(g["setup"], g["trial_id"]) for g in rows}),
        "by_setup": dict(Counter(g["setup"] for g in rows)),
        "by_object": dict(objects),
        "agreement": {"k": agree, "n": n, "rate": agree / n if n else None, "wilson95": wilson(agree, n)},
        "agreement_by_setup": per_setup,
        "agreement_first_triggers": {"k": agree_first, "n": len(first), "rate": agree_first / len(first) if first else None,
                                     "wilson95": wilson(agree_first, len(first))},
        "outcomes_full": dict(Counter(g["full"]["outcome"] for g in rows)),
        "outcomes_fast": dict(Counter(g["fast"][variant_index]["outcome"] for g in rows)),
        "confusion_full_to_fast": dict(confusion),
        "disagreements": dict(kinds),
        "disagreements_by_object": {k: dict(v) for k, v in by_object.items()},
        "knocked_over": {"full": sum(g["full"]["outcome"] == "knocked_over" for g in rows),
                         "fast": sum(g["fast"][variant_index]["outcome"] == "knocked_over" for g in rows)},
        "grasp_time_difference_both_success": {
            "n": len(dt), "mean": sum(dt) / len(dt) if dt else None,
            "median_abs": dt_sorted[len(dt) // 2] if dt else None,
            "max_abs": dt_sorted[-1] if dt else None,
        },
        "cpu_per_grasp_s": {"full": cpu_full / n if n else None, "fast": cpu_fast / n if n else None,
                            "ratio_full_over_fast": cpu_full / cpu_fast if cpu_fast else None,
                            "median_per_grasp_ratio": ratios[len(ratios) // 2] if ratios else None,
                            "by_full_outcome": by_outcome},
        "steps_per_grasp": {"full": steps_full / n if n else None, "fast": steps_fast / n if n else None,
                            "fast_by_solver_iterations": {k: v / n for k, v in sorted(levels.items())} if n else {}},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", action="append", default=[],
                    help="SETUP=N (its first N trials) or SETUP=A:B (trials A to B-1), repeatable")
    ap.add_argument("--max-triggers", type=int, default=3, help="grasp triggers measured per episode")
    ap.add_argument("--variant", action="append", default=[],
                    help="JSON dict of grasping-module constants for a fast variant (tuning); default: the module's")
    ap.add_argument("--out", default="results/bench/grasp_agreement", help="path stem: <out>.jsonl and <out>.json")
    ap.add_argument("--time-cap", type=float, default=12.0,
                    help="s of simulated time an episode may run (its grasps come early; long episodes rarely grasp)")
    ap.add_argument("--look-ahead", type=float, default=2.0)
    ap.add_argument("--time-budget", type=float, default=1.0)
    ap.add_argument("--report", action="store_true", help="only summarise what is stored")
    ap.add_argument("--commands", action="append", default=[],
                    help="with --report: the commands that wrote the log (e.g. its shards), for the record")
    args = ap.parse_args()
    variants = [json.loads(v) for v in args.variant] or [{}]
    stem = Path(args.out)
    log_path, json_path = stem.with_suffix(".jsonl"), stem.with_suffix(".json")
    log_path.parent.mkdir(parents=True, exist_ok=True)
    command = " ".join(sys.argv)

    def write_summary():
        grasps, done = _read(log_path)
        report = {"command": command, "commands": args.commands or [command], "variants": variants,
                  "episodes_done": len(done),
                  "summary": [dict(variant=v, **summarise(grasps, i)) for i, v in enumerate(variants)]}
        tmp = json_path.with_suffix(f".json.{os.getpid()}")
        tmp.write_text(json.dumps(report, indent=1) + "\n")
        os.replace(tmp, json_path)  # several shards may share one log and one summary
        return report

    if args.report:
        print(json.dumps(write_summary()["summary"], indent=1))
        return

    from dgbench.collision.planning_scene import warm_up
    from dgbench.pipeline.episode import Prebuilt
    from dgbench.plugins import prepare_agent
    from dgbench.scenario.grasps import load_grasps
    from dgbench.scenario.suites import load_setup
    from dgbench.sim.assets import robot_urdf, suppress_stderr

    with suppress_stderr():
        import pybullet  # noqa: F401
    spec = prepare_agent("fixed", {"look_ahead": args.look_ahead, "time_budget": args.time_budget})
    agent, grasps = spec.build(), load_grasps()
    robot_urdf()
    warm_up()
    prebuilt = Prebuilt.build()
    _, done = _read(log_path)
    t0 = time.perf_counter()
    for item in args.trials:
        setup, span = item.split("=")
        a, _, b = span.rpartition(":")
        trials = load_setup(setup).trials[int(a or 0):int(b)]
        for trial in trials:
            if (setup, trial.trial_id) in done:
                continue
            status, value = forked(_episode_child, setup, trial, agent, spec.label, grasps, prebuilt, variants,
                                       args.max_triggers, str(log_path), args.time_cap)
            _append(str(log_path), {"episode_done": True, "setup": setup, "trial_id": trial.trial_id,
                                    "result": value if status == "ok" else {"error": value}})
            report = write_summary()
            s = report["summary"][0]
            print(f"[{time.perf_counter() - t0:7.1f} s] {setup} #{trial.trial_id}: "
                  f"{value.get('outcome') if status == 'ok' else 'ERROR ' + value[:200]}; grasps {s['grasps']}, "
                  f"agree {s['agreement']['k']}/{s['agreement']['n']}", flush=True)
    print(json.dumps(write_summary()["summary"], indent=1))


if __name__ == "__main__":
    main()
