"""Episode throughput: episodes per second per core, and where the compute goes.

Runs the first N frozen trials of a setup one after another in this process, each in a child
forked and seeded exactly like the runner's (so the episodes are the benchmark's own rows),
and times from inside the child, exclusively (nested calls are not counted twice):

- world_build: World and PlanningScene construction (robot URDF loads, sphere fitting),
- physics: PyBullet's stepSimulation,
- collision_checks: the planning scene's configuration checks (planner, grasp planner, tools),
- ik: closed-form IK solves, prediction: predictor calls, agent: the agent's act(),
- transport: the kinematic transport's own work between frames (0.3.0; its physics steps and
  checks count as physics and collision checks),
- rest: everything else (the episode loop, OMPL's own work, observations, contact queries).

Besides (not a category, it overlaps them): the grasp execution's share, i.e. the time from
the trigger to the lift (servoing, closing, lifting: 200 solver iterations a step), and the
physics inside it; the part of an episode no planning speed-up touches.

The physics-only floor is the same trial's world, freshly built, stepped for the episode's
simulated time with nothing else (arm at rest); the ratio compute / floor says how far the
episode is from the cost of its simulation alone.

``--baseline REF`` runs the same command on git revision REF (a temporary worktree) first, in
the same run, and prints the ratios; ``--workers 1,2`` adds throughput through the real runner
with 1 and 2 worker processes (wall clock, trials in parallel) and the scaling efficiency.

    python benchmarks/throughput.py --setup blocks_3_6 --agent fixed \\
        --param look_ahead=2 --param time_budget=1 --trials 20 --baseline HEAD~3 --workers 1,2
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from forking import forked  # benchmarks/forking.py, beside this script

CATEGORIES = ("world_build", "physics", "collision_checks", "ik", "prediction", "agent", "transport", "rest")


class _Timers:
    """Exclusive timers: a call's time goes to its category minus the time of timed calls inside it."""

    def __init__(self) -> None:
        self.totals = {k: 0.0 for k in CATEGORIES}
        self._children: list[float] = []
        self.grasp = {"grasp_phase": 0.0, "grasp_physics": 0.0, "grasps": 0}
        self.in_grasp = False

    def grasp_phase(self, fn):
        """`fn` (the episode's grasp execution), its inclusive time counted as the grasp phase."""
        timers = self

        def timed(*a, **k):
            timers.in_grasp, t0 = True, time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                timers.in_grasp = False
                timers.grasp["grasp_phase"] += time.perf_counter() - t0
                timers.grasp["grasps"] += 1

        return timed

    def physics(self, fn):
        """The physics step, exclusively timed; inside the grasp phase also counted there."""
        timers, step = self, self.wrap(fn, "physics")

        def timed(*a, **k):
            if not timers.in_grasp:
                return step(*a, **k)
            t0 = time.perf_counter()
            try:
                return step(*a, **k)
            finally:
                timers.grasp["grasp_physics"] += time.perf_counter() - t0

        return timed

    def wrap(self, fn, key):
        timers = self

        def timed(*a, **k):
            timers._children.append(0.0)
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                elapsed = time.perf_counter() - t0
                inner = timers._children.pop()
                timers.totals[key] += elapsed - inner
                if timers._children:
                    timers._children[-1] += elapsed

        return timed


def _instrument(timers: _Timers) -> None:
    import pybullet

    from dgbench import kinematics
    from dgbench.collision import planning_scene
    from dgbench.pipeline import episode, predictor
    from dgbench.sim import world

    pybullet.stepSimulation = timers.physics(pybullet.stepSimulation)
    episode.Episode._execute_grasp = timers.grasp_phase(episode.Episode._execute_grasp)
    kinematics.ik = timers.wrap(kinematics.ik, "ik")
    scene = planning_scene.PlanningScene
    for name in ("is_valid", "first_invalid", "check_run"):  # newer ones may be missing in a baseline
        if hasattr(scene, name):
            setattr(scene, name, timers.wrap(getattr(scene, name), "collision_checks"))
    scene.__init__ = timers.wrap(scene.__init__, "world_build")
    world.World.__init__ = timers.wrap(world.World.__init__, "world_build")
    for cls in _predictor_classes(predictor):
        cls.predict = timers.wrap(cls.predict, "prediction")
    try:  # 0.3.0: the kinematic transport's own work (its physics and checks are counted apart)
        from dgbench.pipeline import transport

        transport.Transport.run = timers.wrap(transport.Transport.run, "transport")
    except ImportError:
        pass


def _predictor_classes(module) -> list[type]:
    out = [module.ConstantVelocity]
    try:
        from dgbench.pipeline import learned_predictor

        out += [v for v in vars(learned_predictor).values() if isinstance(v, type) and hasattr(v, "predict")
                and v.__module__ == learned_predictor.__name__]
    except ImportError:
        pass
    return out


def _child(trial, setup: str, agent, label: str, grasps, prebuilt=None) -> dict:
    """One episode in this (forked) process, instrumented; then its physics-only floor."""
    from dgbench.pipeline.episode import run_episode
    from dgbench.pipeline.motion_planner import seed_ompl
    from dgbench.seeding import derive_seed

    timers = _Timers()
    _instrument(timers)
    agent.act = timers.wrap(agent.act, "agent")
    seed_ompl(derive_seed(trial.seed, "planner"))
    t0 = time.perf_counter()
    if prebuilt is None:  # a baseline from before prebuilt worlds
        result = run_episode(setup, trial, agent, label, grasps[trial.object])
    else:
        result = run_episode(setup, trial, agent, label, grasps[trial.object], prebuilt=prebuilt)
    total = time.perf_counter() - t0
    out = dict(timers.totals)
    out["rest"] = total - sum(out.values())
    out.update(timers.grasp)
    out.update(total=total, sim=result.trial.episode_time, outcome=result.trial.outcome,
               n_checks=result.trial.collision_checks, floor=_floor(trial, result.trial.episode_time))
    return out


def _floor(trial, seconds: float) -> float:
    """Stepping time of the trial's world for `seconds` with nothing else (not its build)."""
    import pybullet

    try:
        from dgbench.pipeline.grasping import DEFAULT_SOLVER_ITERATIONS
    except ImportError:  # a baseline from before pipeline.grasping (0.2.0)
        from dgbench.pipeline.episode import DEFAULT_SOLVER_ITERATIONS
    from dgbench.sim.world import PHYSICS_DT, World

    w = World(trial)
    pybullet.setPhysicsEngineParameter(numSolverIterations=DEFAULT_SOLVER_ITERATIONS, physicsClientId=w.client)
    n = int(round(seconds / PHYSICS_DT))
    t0 = time.perf_counter()
    w.step(n)
    elapsed = time.perf_counter() - t0
    w.close()
    return elapsed


def _forked(fn, *args) -> dict:
    status, value = forked(fn, *args)
    if status != "ok":
        raise RuntimeError(value)
    return value


def profile(setup: str, agent_name: str, params: dict, n_trials: int, progress: bool = True) -> dict:
    """Figures for the first `n_trials` trials of `setup`, one core, one episode after another."""
    from rich.progress import Progress

    from dgbench.plugins import prepare_agent
    from dgbench.scenario.grasps import load_grasps
    from dgbench.scenario.suites import load_setup
    from dgbench.sim.assets import robot_urdf

    spec = prepare_agent(agent_name, params)
    agent, grasps = spec.build(), load_grasps()
    trials = load_setup(setup).trials[:n_trials]
    robot_urdf()  # as the runner's worker does before it forks episodes
    try:
        from dgbench.pipeline.episode import warm_up
    except ImportError:
        try:  # a baseline from before the pipeline's warm_up
            from dgbench.collision.planning_scene import warm_up
        except ImportError:  # a baseline from before warm_up existed
            warm_up = None
    if warm_up is not None:
        warm_up()
    try:  # as the runner's worker: the world's base and a scene built once, copied into each fork
        from dgbench.pipeline.episode import Prebuilt

        prebuilt = Prebuilt.build()
    except ImportError:
        prebuilt = None
    # One episode untimed first: numba's disk cache of a fresh checkout (a baseline's worktree)
    # is filled by the first process that compiles, so that both sides load, not compile.
    _forked(_child, trials[0], setup, agent, spec.label, grasps, prebuilt)
    rows = []
    t0 = time.perf_counter()
    with Progress(transient=True, disable=not progress) as bar:
        task = bar.add_task(f"{setup}: episodes", total=len(trials))
        for trial in trials:
            rows.append(_forked(_child, trial, setup, agent, spec.label, grasps, prebuilt))
            bar.advance(task)
    wall = time.perf_counter() - t0
    total = sum(x["total"] for x in rows)
    fig = {
        "setup": setup, "agent": spec.label, "trials": len(rows),
        "episodes_per_second_per_core": len(rows) / total,
        "real_time_factor": sum(x["sim"] for x in rows) / total,
        "collision_checks_per_second": sum(x["n_checks"] for x in rows) / max(sum(x["collision_checks"] for x in rows), 1e-12),
        "compute_over_physics_floor": total / sum(x["floor"] for x in rows),
        "seconds_per_episode": total / len(rows),
        "simulated_seconds": sum(x["sim"] for x in rows),
        "collision_checks": sum(x["n_checks"] for x in rows),
        "wall_seconds": wall,
        "outcomes": {o: sum(x["outcome"] == o for x in rows) for o in sorted({x["outcome"] for x in rows})},
        "share": {k: sum(x[k] for x in rows) / total for k in CATEGORIES},
        "grasp_phase_share": sum(x.get("grasp_phase", 0.0) for x in rows) / total,
        "grasp_physics_share": sum(x.get("grasp_physics", 0.0) for x in rows) / total,
        "grasp_executions": sum(x.get("grasps", 0) for x in rows),
    }
    return fig


def scaling(setup: str, agent_name: str, params: dict, n_trials: int, workers: list[int]) -> list[dict]:
    """Throughput through the runner (LocalPool) with each worker count, wall clock."""
    from dgbench.plugins import prepare_agent
    from dgbench.runner import LocalPool, RunSpec, run

    spec = prepare_agent(agent_name, params)
    out = []
    for k in workers:
        with tempfile.TemporaryDirectory() as tmp:
            rs = RunSpec(setup, spec)
            t0 = time.perf_counter()
            run(rs, n_trials, tmp, LocalPool(k))
            wall = time.perf_counter() - t0
        out.append({"workers": k, "trials": n_trials, "wall_seconds": wall, "episodes_per_second": n_trials / wall})
    base = out[0]["episodes_per_second"] / out[0]["workers"]
    for row in out:
        row["efficiency"] = row["episodes_per_second"] / (row["workers"] * base)
    return out


def _table(figs: list[tuple[str, dict]]):
    from rich.table import Table

    t = Table(title=f"{figs[-1][1]['setup']} · {figs[-1][1]['agent']} · {figs[-1][1]['trials']} trials, one core")
    t.add_column("")
    for name, _ in figs:
        t.add_column(name, justify="right")
    if len(figs) == 2:
        t.add_column("after / before", justify="right")

    def row(label, get, fmt="{:.3f}", ratio=True):
        vals = [get(f) for _, f in figs]
        cells = [fmt.format(v) for v in vals]
        if len(figs) == 2:
            cells.append(f"{vals[1] / vals[0]:.2f}x" if ratio and vals[0] else "")
        t.add_row(label, *cells)

    row("episodes / s / core", lambda f: f["episodes_per_second_per_core"])
    row("real-time factor", lambda f: f["real_time_factor"])
    row("collision checks / s", lambda f: f["collision_checks_per_second"], "{:,.0f}")
    row("compute / physics floor", lambda f: f["compute_over_physics_floor"], "{:.1f}")
    row("s per episode", lambda f: f["seconds_per_episode"])
    for k in CATEGORIES:
        row(f"  share {k}", lambda f, k=k: f["share"][k], "{:.1%}", ratio=False)
        row(f"  s/episode {k}", lambda f, k=k: f["share"][k] * f["seconds_per_episode"], "{:.3f}")
    row("grasp phase (overlaps the above)", lambda f: f.get("grasp_phase_share", 0.0), "{:.1%}", ratio=False)
    row("  s/episode grasp phase", lambda f: f.get("grasp_phase_share", 0.0) * f["seconds_per_episode"], "{:.3f}")
    row("  of it physics, s/episode", lambda f: f.get("grasp_physics_share", 0.0) * f["seconds_per_episode"], "{:.3f}")
    row("grasp executions", lambda f: f.get("grasp_executions", 0), "{}", ratio=False)
    row("outcomes", lambda f: f["outcomes"], "{}", ratio=False)
    return t


def main() -> None:
    from rich.console import Console

    from dgbench.plugins import parse_param_args

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--setup", default="blocks_3_6")
    ap.add_argument("--agent", default="fixed")
    ap.add_argument("--param", action="append", default=[], help="agent parameter key=value (repeatable)")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--baseline", default=None, help="git revision to measure first, in the same run")
    ap.add_argument("--workers", default=None, help="comma-separated worker counts for the scaling runs, e.g. 1,2")
    ap.add_argument("--scaling-trials", type=int, default=None, help="trials per scaling run (default: --trials)")
    ap.add_argument("--json", default=None, help="write the figures here (default build/bench/<setup>.json, not committed)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar or table (used for the baseline)")
    args = ap.parse_args()
    params = parse_param_args(args.param)
    console = Console()
    out_path = Path(args.json or f"build/bench/{args.setup}.json")  # results/bench/ holds the committed measurements

    figs: list[tuple[str, dict]] = []
    if args.baseline:
        figs.append((f"before ({args.baseline})", _baseline(args)))
    fig = profile(args.setup, args.agent, params, args.trials, progress=not args.quiet)
    figs.append(("after" if args.baseline else "this tree", fig))
    report = {"command": " ".join(sys.argv), "profile": fig}
    if args.baseline:
        report["baseline"] = {"revision": args.baseline, "profile": figs[0][1]}
    if args.workers:
        counts = [int(x) for x in args.workers.split(",")]
        report["scaling"] = scaling(args.setup, args.agent, params, args.scaling_trials or args.trials, counts)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(report, indent=1) + "\n")
    if args.quiet:
        return
    console.print(_table(figs))
    for row in report.get("scaling", []):
        console.print(f"{row['workers']} worker(s): {row['episodes_per_second']:.3f} episodes/s "
                      f"({row['trials']} trials in {row['wall_seconds']:.1f} s), efficiency {row['efficiency']:.2f}")
    console.print(f"figures written to {out_path}")


def _baseline(args) -> dict:
    """The same profile on another revision, from a temporary worktree, in a subprocess."""
    repo = Path(__file__).resolve().parents[1]
    tmp = Path(tempfile.mkdtemp(prefix="dgbench-baseline-"))
    tree = tmp / "tree"
    subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", str(tree), args.baseline],
                   check=True, capture_output=True)
    try:
        out = tmp / "baseline.json"
        cmd = [sys.executable, str(Path(__file__).resolve()), "--setup", args.setup, "--agent", args.agent,
               "--trials", str(args.trials), "--json", str(out), "--quiet"]
        for p in args.param:
            cmd += ["--param", p]
        env = dict(os.environ, PYTHONPATH=str(tree))
        subprocess.run(cmd, check=True, cwd=tree, env=env)
        return json.loads(out.read_text())["profile"]
    finally:
        subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(tree)], capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
