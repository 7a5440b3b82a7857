"""The broad phase's compiled kernel on an episode's own configurations: time per call, verdicts.

Records every configuration the planning scene hands the compiled kernel
(``sphere_kernel.classify_recorded``, via ``BroadPhase.within_residual`` and ``run_residual``) during
real episodes (the first ``--trials`` trials of ``--setup`` with ``--agent``, forked and seeded like
the runner's), with the kernel arguments of its scene, then replays them through the
kernel alone, recording as the episode's calls do (a revision without the recording kernel
replays through ``classify``): CPU time per call (process time, best of ``--repeat``, since the machine is
shared) and NRT allocations per call. ``--baseline REF`` replays the same calls through the
kernel of git revision REF (a temporary worktree, a subprocess) in alternation with this
tree's, and reports the ratio and the calls whose verdicts differ (there must be none: the
kernel's answers are the planning scene's, so they decide the rows). The calls carry the
kernel's packed arguments, so REF must pack them alike (fa25b1e or later: the packing without the chain's constants); another packing
is refused.

    python benchmarks/kernel.py --agent online_ik --trials 1 --baseline HEAD~1
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path


def record(setup: str, agent_name: str, n_trials: int, path: Path) -> int:
    """Run the episodes (each in a fork) and pickle [(kernel args, (n, 6) configurations)]."""
    from dgbench.collision.planning_scene import warm_up
    from dgbench.pipeline.episode import Prebuilt, run_episode
    from dgbench.pipeline.motion_planner import seed_ompl
    from dgbench.plugins import prepare_agent
    from dgbench.scenario.grasps import load_grasps
    from dgbench.scenario.suites import load_setup
    from dgbench.seeding import derive_seed
    from dgbench.sim.assets import robot_urdf

    spec = prepare_agent(agent_name, {})
    agent, grasps = spec.build(), load_grasps()
    robot_urdf()
    warm_up()
    prebuilt = Prebuilt.build()
    groups: list = []
    for trial in load_setup(setup).trials[:n_trials]:
        r, w = os.pipe()
        if os.fork() == 0:  # the child: record, send, leave (never back into the parent's code)
            code = 1
            try:
                os.close(r)
                calls = _recording()
                seed_ompl(derive_seed(trial.seed, "planner"))
                run_episode(setup, trial, agent, spec.label, grasps[trial.object], prebuilt=prebuilt)
                with os.fdopen(w, "wb") as f:
                    pickle.dump(_grouped(calls), f)
                code = 0
            except BaseException:  # noqa: BLE001  (report, then leave)
                import traceback

                traceback.print_exc()
            finally:
                os._exit(code)
        os.close(w)
        with os.fdopen(r, "rb") as f:
            data = f.read()
        _, status = os.waitpid(-1, 0)
        if status or not data:
            raise SystemExit(f"the episode of trial {trial.trial_id} failed while recording (see above)")
        groups += pickle.loads(data)
    from dgbench.collision import sphere_kernel as sk

    with open(path, "wb") as f:
        pickle.dump({"layout": (sk.FLOATS, sk.INTS, sk.SCALARS), "groups": groups}, f)
    return sum(len(qs) for _, qs, _ in groups)


def _recording() -> list:
    """Wrap the broad phase's compiled entry points so that they log (q, args) as they answer."""
    from dgbench.collision import broad_phase
    from dgbench.collision.sphere_kernel import COLLIDING, FREE, UNDECIDED

    calls: list = []
    bp = broad_phase.BroadPhase
    within, run = bp.within_residual, bp.run_residual

    def code(v) -> int:  # the kernel's verdict behind the answer (a Residual: UNDECIDED)
        return FREE if v is True else COLLIDING if v is False else UNDECIDED

    def within_residual(self, q, limits):
        v = within(self, q, limits)
        if (abs(q) <= limits).all():  # outside the limits the kernel is not asked
            calls.append((q.copy(), self._args, code(v)))
        return v

    def run_residual(self, qs, start, stop, limits):
        j, v = run(self, qs, start, stop, limits)
        calls.extend((qs[i].copy(), self._args, FREE) for i in range(start, j))
        if j < stop and (abs(qs[j]) <= limits).all():
            calls.append((qs[j].copy(), self._args, code(v)))
        return j, v

    bp.within_residual, bp.run_residual = within_residual, run_residual
    return calls


def _grouped(calls: list) -> list:
    import numpy as np

    index: dict[int, int] = {}
    groups: list = []
    for q, args, verdict in calls:
        k = index.setdefault(id(args), len(groups))
        if k == len(groups):
            groups.append((args, [], []))
        groups[k][1].append(q)
        groups[k][2].append(verdict)
    return [(args, np.array(qs), np.array(vs, dtype=np.int8)) for args, qs, vs in groups]


def replay(path: Path, repeat: int, verdicts_out: Path) -> dict:
    """CPU seconds per call (best of `repeat`), allocations per call; verdicts saved."""
    import time

    import numpy as np
    from numba.core.runtime import _nrt_python, rtsys

    from dgbench.collision import sphere_kernel as sk

    with open(path, "rb") as f:
        recorded = pickle.load(f)
    if tuple(recorded["layout"]) != (sk.FLOATS, sk.INTS, sk.SCALARS):
        raise SystemExit("this kernel packs its arguments unlike the recording's: the calls cannot be replayed")
    groups = [(a, qs) for a, qs, _ in recorded["groups"]]
    n = sum(len(qs) for _, qs in groups)
    recording = getattr(sk, "classify_recorded", None)
    # A record of ample length (the kernel indexes it by its own counts of links and obstacles),
    # zeroed after a verdict that is not FREE, as BroadPhase._verdict does.
    rec = None if recording is None else np.zeros(sk.record_size(64, max(len(a[-1]) for a, _ in groups)), dtype=np.int64)

    def call(q, a):
        if recording is None:
            return sk.classify(q, *a)
        v = recording(q, *a, rec)
        if v != sk.FREE:
            rec[:] = 0
        return v

    verdicts = np.array([call(q, a) for a, qs in groups for q in qs], dtype=np.int8)  # also compiles
    np.save(verdicts_out, verdicts)
    in_episode = np.concatenate([vs for _, _, vs in recorded["groups"]])
    _nrt_python.memsys_enable_stats()
    a0 = rtsys.get_allocation_stats().alloc
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        for a, qs in groups:
            for q in qs:
                call(q, a)
        best = min(best, time.process_time() - t0)
    allocations = (rtsys.get_allocation_stats().alloc - a0) / repeat
    return {"calls": n, "us_per_call": best / n * 1e6, "allocations_per_call": allocations / n,
            "unlike_the_episode": int((verdicts != in_episode).sum()),
            "verdicts": {str(v): int((verdicts == v).sum()) for v in (sk.FREE, sk.COLLIDING, sk.UNDECIDED)}}


def _replay_in(tree: Path, calls: Path, repeat: int, verdicts: Path) -> dict:
    """:func:`replay` in a fresh interpreter on `tree`'s dgbench."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(tree), os.environ.get("PYTHONPATH")) if p))
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--replay", str(calls), "--repeat", str(repeat),
                          "--verdicts", str(verdicts)], capture_output=True, text=True, env=env, cwd=tree)
    if out.returncode:
        raise SystemExit(f"the replay on {tree} failed:\n{out.stderr.strip()}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--setup", default="blocks_3_6")
    ap.add_argument("--agent", default="online_ik")
    ap.add_argument("--trials", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=5, help="replays per measurement (the best counts)")
    ap.add_argument("--rounds", type=int, default=3, help="alternations of this tree and the baseline")
    ap.add_argument("--baseline", default=None, help="git revision whose kernel replays the same calls")
    ap.add_argument("--json", default=None, help="write the figures here")
    ap.add_argument("--replay", default=None, help=argparse.SUPPRESS)  # internal: one replay, JSON on stdout
    ap.add_argument("--verdicts", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.replay:
        print(json.dumps(replay(Path(args.replay), args.repeat, Path(args.verdicts))))
        return

    import numpy as np

    repo = Path(__file__).resolve().parents[1]
    tmp = Path(tempfile.mkdtemp(prefix="dgbench-kernel-"))
    tree = None
    try:
        calls = tmp / "calls.pkl"
        n = record(args.setup, args.agent, args.trials, calls)
        print(f"recorded {n:,} kernel calls: {args.agent} on the first {args.trials} trial(s) of {args.setup}")
        if args.baseline:
            tree = tmp / "tree"
            subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", str(tree), args.baseline],
                           check=True, capture_output=True)
        runs: dict[str, list[dict]] = {"this tree": []}
        if tree is not None:
            runs[f"baseline ({args.baseline})"] = []
        for _ in range(args.rounds):
            for name in runs:
                which = repo if name == "this tree" else tree
                runs[name].append(_replay_in(which, calls, args.repeat, tmp / f"{len(runs[name])}-{name[:4]}.npy"))
        report = {"command": " ".join(sys.argv), "calls": n}
        for name, rs in runs.items():
            best = min(rs, key=lambda r: r["us_per_call"])
            report[name] = best
            print(f"{name}: {best['us_per_call']:.2f} us per call (CPU, best of {args.rounds} x {args.repeat}), "
                  f"{best['allocations_per_call']:.1f} allocations per call, verdicts {best['verdicts']} "
                  f"({best['unlike_the_episode']} unlike the episode's)")
        if tree is not None:
            mine, theirs = np.load(tmp / "0-this.npy"), np.load(tmp / "0-base.npy")
            report["verdicts_differing"] = int((mine != theirs).sum())
            report["ratio"] = report["this tree"]["us_per_call"] / report[f"baseline ({args.baseline})"]["us_per_call"]
            print(f"this tree / baseline: {report['ratio']:.3f}x; verdicts differing: {report['verdicts_differing']} of {n:,}")
        if args.json:
            Path(args.json).write_text(json.dumps(report, indent=1))
    finally:
        if tree is not None:
            subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(tree)], capture_output=True)
            subprocess.run(["git", "-C", str(repo), "worktree", "prune"], capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
