"""Grid search over fixed (look-ahead, time budget) pairs, each pair a runner run of the ``fixed`` agent.

The paper (Sec. Baselines) evaluates 8 values evenly spaced over each axis of the action
space, 64 pairs of 2,000 trials on 3-6 Random Blocks, and keeps the best. Here the values
are ``k · max / n`` for k = 1..n (8 values: look-ahead 1, 2, …, 8 s; budget 0.5, 1, …, 4 s):
evenly spaced, holding the paper's (2 s, 1 s), and without a zero budget, which never plans.

A pair (a, b) is evaluated as exactly ``dgbench run --agent fixed --param look_ahead=a
--param time_budget=b --trials T``: the same RunSpec, label and rows, stored by the runner
under ``<out>/runs/<setup>/fixed_look_ahead=a_time_budget=b.parquet``. So a killed grid
loses nothing (the runner's parts) and the same command carries on; pairs already complete
cost only a look at their store. The summary (`GRID_SCHEMA`, one row per pair: success rate
with its 95 % Wilson interval, grasping time mean ± std over successes) goes to
``<out>/grid.parquet`` and the two heatmaps to ``<out>/grid_success_rate.png`` and
``<out>/grid_grasp_time.png``.

Best pair: the highest success rate; ties go to the shorter mean grasping time, then to the
smaller budget and look-ahead. `evaluate_pair` and `pair_score` are shared with BO.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ..api import LOOK_AHEAD_RANGE, TIME_BUDGET_RANGE
from ..plugins import prepare_agent
from ..results.score import SCORE_SCHEMA, wilson_interval
from ..results.store import OUTCOMES, ResultStore, read_table, write_parquet
from ..runner import LocalPool, RunProgress, RunSpec, TrialOutput, benchmark_version, run

HEATMAPS = {"success_rate": "grid_success_rate.png", "grasp_time_mean": "grid_grasp_time.png"}
RUNS = "runs"


# ---------------------------------------------------------------- one pair through the runner


def pair_run_spec(setup: str, look_ahead: float, time_budget: float, version: str, clock: str = "virtual",
                  scenarios_dir: str | None = None) -> RunSpec:
    """The RunSpec `dgbench run --agent fixed --iterations none` builds for this pair (same label, same
    rows; a tuning run stores no iteration rows: `dgbench trace` reruns a trial it is asked about)."""
    agent = prepare_agent("fixed", {"look_ahead": float(look_ahead), "time_budget": float(time_budget)}, check=False)
    return RunSpec(setup, agent, clock, scenarios_dir, iterations="none", benchmark_version=version)


def suite_version(setup: str, scenarios_dir: str | None = None) -> str:
    """The benchmark version of runs on `setup` (suite checksum, cost model, dgbench)."""
    from ..pipeline.clock import COST_MODEL
    from ..scenario.suites import load_setup

    return benchmark_version(load_setup(setup, Path(scenarios_dir) if scenarios_dir else None).checksum, COST_MODEL.version)


def stored_trials(spec: RunSpec, trials: int, runs_dir: str | os.PathLike) -> int:
    """How many of the first `trials` trials of `spec` are already stored."""
    return len([k for k in ResultStore(runs_dir, spec.setup, spec.agent_label).done_ids() if k < trials])


@dataclass(frozen=True)
class PairScore:
    """One evaluated pair: its scores on the first `n_trials` trials."""

    look_ahead: float
    time_budget: float
    agent: str
    n_trials: int
    n_success: int
    success_rate: float
    ci_low: float
    ci_high: float
    grasp_time_mean: float | None
    grasp_time_std: float | None
    outcomes: dict
    benchmark_version: str
    clock: str
    trials_file: str

    def sort_key(self) -> tuple:
        """Larger is better: success rate, then shorter grasping time, smaller budget, smaller look-ahead."""
        gt = -self.grasp_time_mean if self.grasp_time_mean is not None else -math.inf
        return (self.success_rate, gt, -self.time_budget, -self.look_ahead)


def pair_score(spec: RunSpec, trials: int, trials_file: str | os.PathLike) -> PairScore:
    """Scores the first `trials` stored trials of `spec` (what a longer earlier run stored beyond is ignored)."""
    table = read_table(trials_file)
    table = table.filter(pc.less(table.column("trial_id"), trials))
    n = table.num_rows
    if n < trials:
        raise RuntimeError(f"{trials_file}: {n} of the first {trials} trials stored; run the same command to carry on")
    outcomes = table.column("outcome").to_pylist()
    k = outcomes.count("success")
    lo, hi = wilson_interval(k, n)
    gt = pc.filter(table.column("grasp_time"), table.column("success")).to_numpy(zero_copy_only=False).astype(float)
    params = dict(spec.agent.params)
    return PairScore(
        look_ahead=float(params["look_ahead"]), time_budget=float(params["time_budget"]), agent=spec.agent_label,
        n_trials=n, n_success=k, success_rate=k / n, ci_low=lo, ci_high=hi,
        grasp_time_mean=float(gt.mean()) if len(gt) else None, grasp_time_std=float(gt.std(ddof=1)) if len(gt) > 1 else None,
        outcomes={o: outcomes.count(o) for o in OUTCOMES}, benchmark_version=spec.benchmark_version, clock=spec.clock,
        trials_file=str(trials_file),
    )


def evaluate_pair(spec: RunSpec, trials: int, runs_dir: str | os.PathLike, workers: int,
                  on_result: Callable[[TrialOutput, RunProgress], None] | None = None) -> PairScore:
    """Runs (or resumes) the first `trials` trials of `spec` through the runner, then scores them."""
    store = run(spec, trials, str(runs_dir), LocalPool(workers), on_result)
    return pair_score(spec, trials, store.trials_path)


def best(scores: list[PairScore]) -> PairScore:
    """The best pair (see `PairScore.sort_key`)."""
    if not scores:
        raise ValueError("no evaluated pairs")
    return max(scores, key=PairScore.sort_key)


# ---------------------------------------------------------------- the grid


@dataclass(frozen=True)
class GridSpec:
    """What a grid search evaluates: the coarse grid, or (``centre`` given) its second stage, a
    ``fine`` x ``fine`` grid at half the coarse step around the coarse grid's best pair, which
    spans that pair's neighbours and re-uses their stored runs."""

    setup: str = "blocks_3_6"
    values: int = 8  # per axis
    trials: int = 2000  # per pair
    clock: str = "virtual"
    scenarios_dir: str | None = None
    centre: tuple[float, float] | None = None  # stage 2 around this (look-ahead, budget)
    fine: int = 5  # stage 2's values per axis

    def __post_init__(self):
        if self.values < 1 or self.trials < 1 or self.fine < 2:
            raise ValueError(f"values={self.values}, trials={self.trials}, fine={self.fine}: at least 1, 1 and 2")

    @property
    def stem(self) -> str:
        """File names of this stage's summary and heatmaps: grid.parquet or grid_fine.parquet."""
        return "grid" if self.centre is None else "grid_fine"

    def axes(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(look-aheads, time budgets): ``k · max / n``, k = 1..n, rounded to the millisecond; or
        stage 2's values around the centre."""
        if self.centre is None:
            return grid_values(self.values)
        return fine_values(self.centre, self.values, self.fine)

    def pairs(self) -> list[tuple[float, float]]:
        looks, budgets = self.axes()
        return [(a, b) for b in budgets for a in looks]


def grid_values(n: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """`n` values evenly spaced over each axis, ending at its maximum."""
    axis = lambda high: tuple(round(high * k / n, 3) for k in range(1, n + 1))  # noqa: E731
    return axis(LOOK_AHEAD_RANGE[1]), axis(TIME_BUDGET_RANGE[1])


def fine_values(centre: tuple[float, float], n: int, m: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """`m` values per axis at half the step of an `n`-value grid, centred on `centre`, inside
    (0, max]: with m = 5 they reach the coarse neighbours on each side."""
    def axis(c: float, high: float) -> tuple[float, ...]:
        h = high / n / 2
        vals = (round(c + h * (k - (m - 1) / 2), 3) for k in range(m))
        return tuple(v for v in vals if 0.0 < v <= high + 1e-9)

    return axis(centre[0], LOOK_AHEAD_RANGE[1]), axis(centre[1], TIME_BUDGET_RANGE[1])


@dataclass(frozen=True)
class GridProgress:
    """For a progress bar: `done` of `total` trials over all pairs (stored ones included), and
    the current pair's `pair_done` of the spec's trials, with this run's successes in it."""

    pair: tuple[float, float]
    index: int
    n_pairs: int
    pair_done: int
    pair_successes: int
    done: int
    total: int


@dataclass(frozen=True)
class GridResult:
    scores: list[PairScore]
    best: PairScore
    table: pa.Table
    summary_path: Path
    heatmaps: list[Path]


def _grid_schema() -> pa.Schema:
    """A pair's row is the score of its run (`SCORE_SCHEMA`'s columns, which define them), less
    what a pair never lacks (the expected count, completeness), with the pair and the choice."""
    score = {f.name: f for f in SCORE_SCHEMA}
    pair = [pa.field("look_ahead", pa.float64(), False, {"doc": "T_L (s)"}),
            pa.field("time_budget", pa.float64(), False, {"doc": "T_T (s)"})]
    chosen = pa.field("best", pa.bool_(), False, {"doc": "the pair chosen (highest success rate; ties: shorter grasp time)"})
    scores = [score[n] for n in SCORE_SCHEMA.names if n not in ("setup", "n_expected", "complete", *_LAST)]
    return pa.schema([score["setup"], *pair, *scores, chosen, *(score[n] for n in _LAST)])


_LAST = ("benchmark_version", "clock", "trials_file")
GRID_SCHEMA = _grid_schema()


def scores_table(setup: str, scores: list[PairScore], chosen: PairScore | None) -> pa.Table:
    rows = []
    for s in scores:
        rows.append({
            "setup": setup, "look_ahead": s.look_ahead, "time_budget": s.time_budget, "agent": s.agent,
            "n_trials": s.n_trials, "success_rate": s.success_rate, "ci_low": s.ci_low,
            "ci_high": s.ci_high, "grasp_time_mean": s.grasp_time_mean, "grasp_time_std": s.grasp_time_std,
            **{f"n_{o}": s.outcomes[o] for o in OUTCOMES}, "best": s is chosen,
            "benchmark_version": s.benchmark_version, "clock": s.clock, "trials_file": s.trials_file,
        })
    return pa.Table.from_pylist(rows, schema=GRID_SCHEMA)


def run_grid(spec: GridSpec, out_dir: str | os.PathLike, workers: int,
             on_progress: Callable[[GridProgress], None] | None = None) -> GridResult:
    """Evaluates every pair (resuming what is stored), then writes the summary and the heatmaps."""
    out = Path(out_dir)
    runs_dir = out / RUNS
    version = suite_version(spec.setup, spec.scenarios_dir)
    specs = [pair_run_spec(spec.setup, a, b, version, spec.clock, spec.scenarios_dir) for a, b in spec.pairs()]
    stored = [stored_trials(s, spec.trials, runs_dir) for s in specs]
    total = len(specs) * spec.trials
    scores = []
    for i, (pair, rs) in enumerate(zip(spec.pairs(), specs)):
        before = sum(stored) - stored[i]

        def report(out_: TrialOutput | None, prog: RunProgress, i=i, pair=pair, before=before) -> None:
            if on_progress:
                on_progress(GridProgress(pair, i, len(specs), prog.done, prog.successes, before + prog.done, total))

        report(None, RunProgress(done=stored[i], resumed=stored[i], total=spec.trials))
        scores.append(evaluate_pair(rs, spec.trials, runs_dir, workers, report))
        stored[i] = spec.trials
    chosen = best(scores)
    table = scores_table(spec.setup, scores, chosen)
    out.mkdir(parents=True, exist_ok=True)
    summary = out / f"{spec.stem}.parquet"
    write_parquet(table, summary)
    pngs = draw_heatmaps(table, spec, out)
    write_parquet(neighbour_tests(table, spec), out / f"{spec.stem}_neighbours.parquet")
    return GridResult(scores, chosen, table, summary, pngs)


def read_grid(out_dir: str | os.PathLike, stem: str = "grid") -> pa.Table:
    """A finished stage's summary (`run_grid`), or a RuntimeError saying how to make it."""
    path = Path(out_dir) / f"{stem}.parquet"
    if not path.exists():
        raise RuntimeError(f"{path}: no such grid summary; run `dgbench tune grid` (without --refine) first")
    return pq.read_table(path)


# ---------------------------------------------------------------- the best pair against its neighbours

NEIGHBOUR_SCHEMA = pa.schema([
    pa.field("look_ahead", pa.float64(), False, {"doc": "the neighbour's T_L (s)"}),
    pa.field("time_budget", pa.float64(), False, {"doc": "the neighbour's T_T (s)"}),
    pa.field("n_trials", pa.int64(), False, {"doc": "paired trials (the same trial ids)"}),
    pa.field("success_rate", pa.float64(), False, {"doc": "the neighbour's"}),
    pa.field("best_success_rate", pa.float64(), False, {"doc": "the best pair's, on the same trials"}),
    pa.field("b", pa.int64(), False, {"doc": "trials the best pair grasped and the neighbour did not"}),
    pa.field("c", pa.int64(), False, {"doc": "trials the neighbour grasped and the best pair did not"}),
    pa.field("mcnemar_p", pa.float64(), False, {"doc": "two-sided exact McNemar p-value"}),
])


def neighbour_tests(table: pa.Table, spec: GridSpec) -> pa.Table:
    """The chosen pair against each adjacent cell of the grid (8-neighbourhood), paired on the
    same trials (McNemar's exact test): is the best pair better than what surrounds it, or only
    the top of a plateau?"""
    from ..results.score import mcnemar_exact

    looks, budgets = spec.axes()
    rows = table.to_pylist()
    chosen = next(r for r in rows if r["best"])
    ci, cj = looks.index(chosen["look_ahead"]), budgets.index(chosen["time_budget"])

    def outcomes(r: dict) -> dict[int, bool]:
        t = read_table(r["trials_file"])
        ok = dict(zip(t.column("trial_id").to_pylist(), t.column("success").to_pylist()))
        return {k: v for k, v in ok.items() if k < r["n_trials"]}

    ref = outcomes(chosen)
    out = []
    for r in rows:
        i, j = looks.index(r["look_ahead"]), budgets.index(r["time_budget"])
        if (i, j) == (ci, cj) or abs(i - ci) > 1 or abs(j - cj) > 1:
            continue
        other = outcomes(r)
        ids = sorted(set(ref) & set(other))
        b = sum(ref[k] and not other[k] for k in ids)
        c = sum(other[k] and not ref[k] for k in ids)
        out.append({"look_ahead": r["look_ahead"], "time_budget": r["time_budget"], "n_trials": len(ids),
                    "success_rate": sum(other[k] for k in ids) / max(len(ids), 1),
                    "best_success_rate": sum(ref[k] for k in ids) / max(len(ids), 1),
                    "b": b, "c": c, "mcnemar_p": mcnemar_exact(b, c)})
    return pa.Table.from_pylist(out, schema=NEIGHBOUR_SCHEMA)


# ---------------------------------------------------------------- heatmaps


def draw_heatmaps(table: pa.Table, spec: GridSpec, out_dir: Path) -> list[Path]:
    """Success rate and mean grasping time over the grid, the chosen pair outlined; PNGs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    looks, budgets = spec.axes()
    rows = table.to_pylist()
    chosen = next(r for r in rows if r["best"])
    paths = []
    for column, name in HEATMAPS.items():
        grid = np.full((len(budgets), len(looks)), np.nan)
        for r in rows:
            grid[budgets.index(r["time_budget"]), looks.index(r["look_ahead"])] = np.nan if r[column] is None else r[column]
        fig, ax = plt.subplots(figsize=(max(5.5, 1.5 + 0.75 * len(looks)), max(4.0, 1.4 + 0.6 * len(budgets))), dpi=110)
        cmap = "viridis" if column == "success_rate" else "viridis_r"
        image = ax.imshow(grid, origin="lower", cmap=cmap, aspect="auto",
                          vmin=0.0 if column == "success_rate" else None, vmax=1.0 if column == "success_rate" else None)
        for (y, x), v in np.ndenumerate(grid):
            text = "—" if np.isnan(v) else (f"{v:.2f}" if column == "success_rate" else f"{v:.1f}")
            light = not np.isnan(v) and np.dot(image.cmap(image.norm(v))[:3], (0.299, 0.587, 0.114)) > 0.5
            ax.text(x, y, text, ha="center", va="center", fontsize=8, color="black" if light or np.isnan(v) else "white")
        cx, cy = looks.index(chosen["look_ahead"]), budgets.index(chosen["time_budget"])
        ax.add_patch(Rectangle((cx - 0.5, cy - 0.5), 1, 1, fill=False, edgecolor="red", linewidth=2))
        ax.set_xticks(range(len(looks)), [f"{v:g}" for v in looks])
        ax.set_yticks(range(len(budgets)), [f"{v:g}" for v in budgets])
        ax.set_xlabel("look-ahead T_L (s)")
        ax.set_ylabel("time budget T_T (s)")
        what = "success rate" if column == "success_rate" else "grasping time (s), successes only"
        stage = "" if spec.centre is None else f", finer grid around ({spec.centre[0]:g}, {spec.centre[1]:g})"
        ax.set_title(f"{spec.setup}: {what}\n{spec.trials} trial(s) per pair{stage}; best (red) "
                     f"T_L={chosen['look_ahead']:g} s, T_T={chosen['time_budget']:g} s", fontsize=9)
        fig.colorbar(image, ax=ax)
        fig.text(0.01, 0.005, chosen["benchmark_version"], fontsize=6, color="grey")
        fig.tight_layout()
        path = out_dir / name.replace("grid", spec.stem, 1)
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths


def shown_path(path: str | os.PathLike) -> str:
    """`path` as a tuned file records it: relative to the working directory when inside it
    (a file shipped in the repository must not name one machine's folders), else as given."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def command(spec: GridSpec, out_dir: str | os.PathLike) -> str:
    """The command that reproduces (or resumes) this grid."""
    scen = f" --scenarios {spec.scenarios_dir}" if spec.scenarios_dir else ""
    refine = "" if spec.centre is None else f" --refine --fine {spec.fine}"
    return (f"dgbench tune grid --setup {spec.setup} --values {spec.values} --trials {spec.trials}{refine} "
            f"--out {shown_path(out_dir)}{scen}")


def protocol(spec: GridSpec):
    """The tuned file's protocol record of this grid (stage 2 counts its new pairs only)."""
    from ..api.tuned import Protocol

    if spec.centre is None:
        return Protocol(trials=spec.trials, values=spec.values)
    coarse = set(GridSpec(values=spec.values).pairs())
    new = [p for p in spec.pairs() if p not in coarse]
    return Protocol(trials=spec.trials, values=spec.values, refine_values=spec.fine, refine_pairs=len(new))
