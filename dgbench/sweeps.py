"""The paper's two sweeps, run through the runner and summarised from their trial tables.

- **Obstacles** (paper, Fig. "Success rate with the number of obstacles"): each agent on the
  setups ``blocks_0`` … ``blocks_9`` (exactly n random blocks), the same frozen trials per n.
- **Meta-parameters around the tuned pair** (``dgbench sweep params``; paper, Fig. 5 "Comparison
  with different fixed meta-parameters"): one meta-parameter kept at the tuned pair, the other
  varied, as runs of the ``fixed`` agent on one setup; the meta-controllers' runs on that setup, where given, are drawn beside them.

Every point is exactly a ``dgbench run`` (same RunSpec, label and rows; iteration rows not
stored), stored in the sweep's own results folder, so a killed sweep loses nothing and the
same command carries on. The summaries read the trial tables only (:func:`dgbench.results.score.score`)
and the figures are drawn from them (:mod:`dgbench.results.sweep_plot`).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

OBSTACLE_SETUPS = tuple(f"blocks_{n}" for n in range(10))
BUDGETS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0)  # s, T_T of the budget sweep (and the tuned one)
LOOK_AHEADS = (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0)  # s, T_L of the look-ahead sweep (and the tuned one)
_FIXED = re.compile(r"^fixed_look_ahead=([0-9.]+)_time_budget=([0-9.]+)$")


@dataclass(frozen=True)
class Point:
    """One run of a sweep: `agent` with `params` on `setup`."""

    setup: str
    agent: str
    params: tuple[tuple[str, object], ...] = ()


@dataclass(frozen=True)
class SweepProgress:
    point: Point
    index: int
    n_points: int
    done: int  # of this point's trials, stored ones included
    trials: int


def obstacle_points(agents: list[str]) -> list[Point]:
    return [Point(s, a) for s in OBSTACLE_SETUPS for a in agents]


def param_sweep_points(setup: str, centre: tuple[float, float]) -> list[Point]:
    """The budget sweep at the centre's look-ahead, then the look-ahead sweep at its budget
    (each holding the centre's own value; the centre is run once)."""
    la, tb = centre
    pairs = [(la, b) for b in sorted(set(BUDGETS) | {tb})] + [(a, tb) for a in sorted(set(LOOK_AHEADS) | {la})]
    seen: list[tuple[float, float]] = []
    for p in pairs:
        if p not in seen:
            seen.append(p)
    return [Point(setup, "fixed", (("look_ahead", a), ("time_budget", b))) for a, b in seen]


def run_points(points: list[Point], trials: int, out_dir: str | Path, workers: int,
               on_progress: Callable[[SweepProgress], None] | None = None) -> None:
    """Runs (or resumes) the first `trials` trials of every point into `out_dir`."""
    from .plugins import prepare_agent
    from .runner import LocalPool, RunSpec, run
    from .scenario.suites import load_setup

    for i, pt in enumerate(points):
        agent = prepare_agent(pt.agent, dict(pt.params))
        suite = load_setup(pt.setup)
        n = min(trials, len(suite.trials))
        spec = RunSpec(pt.setup, agent, iterations="none")

        def report(_out, prog, i=i, pt=pt, n=n) -> None:
            if on_progress:
                on_progress(SweepProgress(pt, i, len(points), prog.done, n))

        if on_progress:
            on_progress(SweepProgress(pt, i, len(points), 0, n))
        run(spec, n, str(out_dir), LocalPool(workers), report)


def fixed_pair(agent_label: str) -> tuple[float, float] | None:
    """(T_L, T_T) of a ``fixed`` run's label, None for any other agent."""
    m = _FIXED.match(agent_label)
    return (float(m.group(1)), float(m.group(2))) if m else None


def summary(out_dir: str | Path) -> pa.Table:
    """Every run in the sweep's folder, scored (success with its interval, grasping time),
    with the fixed pair's T_L and T_T where the run is of the ``fixed`` agent."""
    from .results.score import score

    table = score(out_dir, write=False)
    pairs = [fixed_pair(a) for a in table.column("agent").to_pylist()]
    table = table.append_column("look_ahead", pa.array([p[0] if p else None for p in pairs], pa.float64()))
    return table.append_column("time_budget", pa.array([p[1] if p else None for p in pairs], pa.float64()))


def others_on_first(results_dir: str | Path, setup: str, trials: int) -> pa.Table:
    """Score rows of the agents other than ``fixed`` in `results_dir` on `setup`, over their first
    `trials` trials only: the trials of the sweep's points, so that lines and points compare the
    same episodes (a leaderboard run's 2,000 would put its own trial sample beside the points')."""
    import dataclasses

    import pyarrow.compute as pc

    from .results.score import SCORE_SCHEMA, load_runs, score_run

    runs, _ = load_runs(results_dir, exclude_mismatched=True)
    rows = [score_run(dataclasses.replace(r, trials=r.trials.filter(pc.less(r.trials.column("trial_id"), trials))))
            for r in runs if r.setup == setup and fixed_pair(r.agent) is None]
    return pa.Table.from_pylist(rows, schema=SCORE_SCHEMA)


def tuned_centre() -> tuple[float, float]:
    """The grid search's tuned pair (dgbench/data/tuned/grid_search.json)."""
    from .api.tuned import default_path, read

    t = read(default_path("grid_search"), "grid_search")
    return t.look_ahead, t.time_budget
