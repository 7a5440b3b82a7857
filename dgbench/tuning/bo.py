"""Bayesian optimisation of a fixed (look-ahead, time budget) pair with SMAC3, each evaluation a runner run.

The paper (Sec. Baselines) runs SMAC3 with a random-forest surrogate and expected improvement
for 300 iterations of 1,000 trials on 3-6 Random Blocks. Here: SMAC3's
`HyperparameterOptimizationFacade` (a random forest on log-scaled costs, log expected
improvement, a Sobol initial design, local and random search for the acquisition, 20 %
interleaved random configurations) over look-ahead in [0, 8] s x time budget in [0, 4] s,
deterministic (an evaluation of a pair on the first T trials always gives the same rows),
minimising 1 - success rate. A proposal is rounded to the millisecond and evaluated as exactly
``dgbench run --agent fixed`` would (`grid.evaluate_pair`, stored under ``<out>/runs/``).

Resuming. The history (``<out>/history.parquet``, one row per evaluation) is the record, not
SMAC's own files: SMAC is rebuilt with the same seed and initial design and the history is
replayed through ask/tell (SMAC is deterministic given its seed and the costs told, so each
replayed proposal must equal the recorded one; a mismatch, e.g. another SMAC version, is
refused). Its proposals also depend on Python's string hashing, so SMAC runs in a child
interpreter with a fixed PYTHONHASHSEED (`SmacProcess`). The evaluation that was running when
the run was killed is then proposed again and its trials resume from the runner's store. A
finished history is not replayed (rewriting its best-pair file needs no SMAC). So a killed run loses nothing, and a finished one
can be extended with a larger ``iterations`` (with the same ``initial`` design size:
the default, SMAC's rule min(20, iterations / 4), depends on ``iterations``; the history
records it, pass it as ``--initial`` to extend).

Best pair: the highest success rate over the evaluations, ties as in the grid (shorter grasping
time, then smaller budget and look-ahead).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import pyarrow as pa

from ..api import LOOK_AHEAD_RANGE, TIME_BUDGET_RANGE
from ..results.store import read_table, write_parquet
from ..runner import RunProgress
from .grid import PairScore, best, evaluate_pair, pair_run_spec, shown_path, suite_version

HISTORY_FILE = "history.parquet"
HISTORY_PLOT = "bo_history.png"
RUNS = "runs"
DECIMALS = 3  # proposals are evaluated at millisecond resolution (short, stable labels)


def initial_design_size(iterations: int) -> int:
    """SMAC's HPO default: 10 configurations per hyperparameter, at most a quarter of the budget."""
    return max(1, min(20, iterations // 4))


@dataclass(frozen=True)
class BOSpec:
    """What a BO run optimises and how long."""

    setup: str = "blocks_3_6"
    iterations: int = 300
    trials: int = 1000  # per evaluation
    seed: int = 0
    initial: int | None = None  # Sobol configurations; None: initial_design_size(iterations)
    clock: str = "virtual"
    scenarios_dir: str | None = None

    def __post_init__(self):
        if self.iterations < 1 or self.trials < 1:
            raise ValueError(f"iterations={self.iterations}, trials={self.trials}: both must be at least 1")
        if self.initial is not None and self.initial < 1:
            raise ValueError(f"initial={self.initial}: at least 1")

    @property
    def initial_design(self) -> int:
        return self.initial if self.initial is not None else initial_design_size(self.iterations)


HISTORY_SCHEMA = pa.schema(
    [
        pa.field("iteration", pa.int64(), False, {"doc": "evaluation index, from 0"}),
        pa.field("look_ahead", pa.float64(), False, {"doc": "T_L evaluated (s): SMAC's proposal rounded to the ms"}),
        pa.field("time_budget", pa.float64(), False, {"doc": "T_T evaluated (s)"}),
        pa.field("proposed_look_ahead", pa.float64(), False, {"doc": "SMAC's proposal (s)"}),
        pa.field("proposed_time_budget", pa.float64(), False),
        pa.field("origin", pa.string(), False, {"doc": "where SMAC's proposal came from (initial design, local search, random)"}),
        pa.field("cost", pa.float64(), False, {"doc": "1 - success rate, told to SMAC"}),
        pa.field("success_rate", pa.float64(), False),
        pa.field("ci_low", pa.float64(), False, {"doc": "95% Wilson score interval"}),
        pa.field("ci_high", pa.float64(), False),
        pa.field("grasp_time_mean", pa.float64(), True, {"doc": "s, successes only"}),
        pa.field("grasp_time_std", pa.float64(), True),
        pa.field("n_trials", pa.int64(), False),
        pa.field("n_success", pa.int64(), False),
        pa.field("agent", pa.string(), False, {"doc": "the fixed agent's label: the run's file name"}),
        pa.field("best_look_ahead", pa.float64(), False, {"doc": "best pair so far (incumbent)"}),
        pa.field("best_time_budget", pa.float64(), False),
        pa.field("best_success_rate", pa.float64(), False),
        pa.field("seconds", pa.float64(), False, {"doc": "wall seconds of this evaluation in the run that made it"}),
        pa.field("setup", pa.string(), False),
        pa.field("seed", pa.int64(), False),
        pa.field("initial_design", pa.int64(), False),
        pa.field("trials_per_evaluation", pa.int64(), False),
        pa.field("benchmark_version", pa.string(), False),
        pa.field("clock", pa.string(), False),
        pa.field("smac_version", pa.string(), False),
        pa.field("trials_file", pa.string(), False),
    ]
)


@dataclass(frozen=True)
class BOProgress:
    """For a progress bar: evaluation `iteration` of `iterations`, its pair and trials done,
    and the best success rate so far (None before the first evaluation)."""

    iteration: int
    iterations: int
    pair: tuple[float, float]
    trials_done: int
    trials: int
    best_success_rate: float | None
    replayed: int


@dataclass(frozen=True)
class BOResult:
    scores: list[PairScore]
    best: PairScore
    history: pa.Table
    history_path: Path
    plot_path: Path | None = None


class HistoryError(RuntimeError):
    """A history that cannot be resumed with these options; the message says which and why."""


def smac_version() -> str:
    return metadata.version("smac")


def _optimizer(spec: BOSpec, out: Path):
    """SMAC's HPO facade over the action space, driven by ask/tell (no target function runs in SMAC)."""
    from ConfigSpace import ConfigurationSpace, Float
    from smac import HyperparameterOptimizationFacade as HPO
    from smac import Scenario

    space = ConfigurationSpace(seed=spec.seed)
    space.add([Float("look_ahead", LOOK_AHEAD_RANGE), Float("time_budget", TIME_BUDGET_RANGE)])
    scenario = Scenario(space, name="bo", output_directory=out / "smac", deterministic=True,
                        n_trials=spec.iterations, seed=spec.seed)
    # max_ratio=1: the initial design's size must not depend on n_trials, so that a run can be extended.
    initial = HPO.get_initial_design(scenario, n_configs=spec.initial_design, max_ratio=1.0)

    def never_called(config, seed: int = 0) -> float:
        raise RuntimeError("SMAC's target function is not used: evaluations go through the runner")

    return HPO(scenario, never_called, initial_design=initial, overwrite=True, logging_level=40)


def _proposal(info) -> tuple[float, float, float, float, str]:
    c = info.config
    la, tb = float(c["look_ahead"]), float(c["time_budget"])
    return round(la, DECIMALS), round(tb, DECIMALS), la, tb, str(getattr(c, "origin", "") or "")


HASH_SEED = "0"  # SMAC's proposals depend on Python's string hashing (set order in its search)


def _smac_server(conn, spec: BOSpec, out: str) -> None:
    """SMAC's side of `SmacProcess`: answers "ask" with a proposal and "tell" with nothing."""
    import warnings

    from smac.runhistory.dataclasses import TrialValue

    # its random forest asks for parallel jobs, which a daemon process cannot start: one job, said once per fit
    warnings.filterwarnings("ignore", message="Loky-backed parallel loops cannot be called in a multiprocessing")

    smac, pending = _optimizer(spec, Path(out)), None
    while True:
        message = conn.recv()
        if message[0] == "ask":
            pending = smac.ask()
            conn.send(_proposal(pending))
        elif message[0] == "tell":
            smac.tell(pending, TrialValue(cost=message[1]))
            pending = None
            conn.send(None)
        else:
            conn.close()
            return


class SmacProcess:
    """SMAC driven by ask/tell in a child interpreter started with PYTHONHASHSEED=0.

    SMAC3's local search iterates over sets, so with Python's per-process string hashing the
    same seed and the same costs gave other proposals in another process: a history could not
    be replayed, a run not repeated. A fresh interpreter with a fixed hash seed makes the
    proposals a function of (seed, costs told) again, whatever this process's hash seed.
    """

    def __init__(self, spec: BOSpec, out: Path):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # a new interpreter: it reads PYTHONHASHSEED at start
        self._conn, child = ctx.Pipe()
        before = os.environ.get("PYTHONHASHSEED")
        os.environ["PYTHONHASHSEED"] = HASH_SEED
        try:
            self._proc = ctx.Process(target=_smac_server, args=(child, spec, str(out)), daemon=True)
            self._proc.start()
        finally:
            if before is None:
                del os.environ["PYTHONHASHSEED"]
            else:
                os.environ["PYTHONHASHSEED"] = before
            child.close()  # the child has its own copy; ours would keep a dead child's pipe open

    def _call(self, *message):
        try:
            self._conn.send(message)
            return self._conn.recv()
        except (EOFError, BrokenPipeError, ConnectionResetError):
            self._proc.join(1)  # collected, so that its exit code is known
            raise RuntimeError(f"SMAC's process ended unexpectedly (exit code {self._proc.exitcode})") from None

    def ask(self) -> tuple[float, float, float, float, str]:
        """(look-ahead, budget) rounded to the ms, SMAC's own values, and where they came from."""
        return self._call("ask")

    def tell(self, cost: float) -> None:
        self._call("tell", float(cost))

    def close(self) -> None:
        if self._proc.is_alive():
            try:
                self._conn.send(("close",))
            except (BrokenPipeError, OSError):
                pass
            self._proc.join(10)
        if self._proc.is_alive():
            self._proc.kill()
        self._conn.close()

    def __enter__(self) -> SmacProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _check_history(rows: list[dict], spec: BOSpec, version: str, path: Path) -> None:
    if not rows:
        return
    first = rows[0]
    want = {"setup": spec.setup, "seed": spec.seed, "initial_design": spec.initial_design,
            "trials_per_evaluation": spec.trials, "benchmark_version": version, "clock": spec.clock}
    flags = {"setup": "--setup", "seed": "--seed", "initial_design": "--initial", "trials_per_evaluation": "--trials"}
    for key, value in want.items():
        if first[key] != value:
            how = f"pass {flags[key]} {first[key]}" if key in flags else "move it away"
            raise HistoryError(f"{path} was made with {key} = {first[key]!r}, this run has {value!r}: "
                               f"{how} to resume it, or pass another --out")


def run_bo(spec: BOSpec, out_dir: str | os.PathLike, workers: int,
           on_progress: Callable[[BOProgress], None] | None = None) -> BOResult:
    """Runs (or resumes, or extends) the optimisation; the history is rewritten after every evaluation."""
    out = Path(out_dir)
    runs_dir = out / RUNS
    history_path = out / HISTORY_FILE
    version = suite_version(spec.setup, spec.scenarios_dir)
    rows = read_table(history_path, HISTORY_SCHEMA).to_pylist() if history_path.exists() else []
    _check_history(rows, spec, version, history_path)
    scores = [_score_of(row) for row in rows[: spec.iterations]]
    if len(scores) < spec.iterations:  # a finished history needs no SMAC (e.g. to rewrite the tuned file)
        with SmacProcess(spec, out) as smac:
            _replay(smac, rows, history_path)
            _evaluate(smac, spec, rows, scores, version, runs_dir, history_path, workers, on_progress)
    history = pa.Table.from_pylist(rows[: spec.iterations], schema=HISTORY_SCHEMA)
    return BOResult(scores, best(scores), history, history_path, draw_history(history, out / HISTORY_PLOT))


def _replay(smac: SmacProcess, rows: list[dict], history_path: Path) -> None:
    """Tell SMAC the stored evaluations again; each of its proposals must be the stored one."""
    for row in rows:
        la, tb, *_ = smac.ask()
        if (la, tb) != (row["look_ahead"], row["time_budget"]):
            raise HistoryError(
                f"{history_path}: replaying evaluation {row['iteration']}, SMAC {smac_version()} proposes "
                f"({la}, {tb}) where the history has ({row['look_ahead']}, {row['time_budget']}) "
                f"(made with SMAC {row['smac_version']}); pass another --out to start afresh")
        smac.tell(row["cost"])


def _evaluate(smac: SmacProcess, spec: BOSpec, rows: list[dict], scores: list[PairScore], version: str,
              runs_dir: Path, history_path: Path, workers: int, on_progress) -> None:
    """The evaluations after the stored ones, each appended to `rows` and written at once."""
    replayed = len(scores)
    for i in range(replayed, spec.iterations):
        la, tb, pla, ptb, origin = smac.ask()
        rs = pair_run_spec(spec.setup, la, tb, version, spec.clock, spec.scenarios_dir)
        so_far = best(scores).success_rate if scores else None

        def report(_out, prog, i=i, pair=(la, tb), so_far=so_far) -> None:
            if on_progress:
                on_progress(BOProgress(i, spec.iterations, pair, prog.done, spec.trials, so_far, replayed))

        t0 = time.perf_counter()
        report(None, RunProgress(total=spec.trials))
        score = evaluate_pair(rs, spec.trials, runs_dir, workers, report)
        cost = 1.0 - score.success_rate
        scores.append(score)
        incumbent = best(scores)
        rows.append({
            "iteration": i, "look_ahead": la, "time_budget": tb, "proposed_look_ahead": pla,
            "proposed_time_budget": ptb, "origin": origin, "cost": cost,
            "success_rate": score.success_rate, "ci_low": score.ci_low, "ci_high": score.ci_high,
            "grasp_time_mean": score.grasp_time_mean, "grasp_time_std": score.grasp_time_std,
            "n_trials": score.n_trials, "n_success": score.n_success, "agent": score.agent,
            "best_look_ahead": incumbent.look_ahead, "best_time_budget": incumbent.time_budget,
            "best_success_rate": incumbent.success_rate, "seconds": time.perf_counter() - t0, "setup": spec.setup,
            "seed": spec.seed, "initial_design": spec.initial_design, "trials_per_evaluation": spec.trials,
            "benchmark_version": version, "clock": spec.clock, "smac_version": smac_version(),
            "trials_file": score.trials_file,
        })
        history_path.parent.mkdir(parents=True, exist_ok=True)
        write_parquet(pa.Table.from_pylist(rows, schema=HISTORY_SCHEMA), history_path)
        smac.tell(cost)  # after the row is stored: a SMAC that dies here loses no evaluation


def draw_history(history: pa.Table, path: Path) -> Path:
    """The optimisation at a glance (PNG): each evaluation's success rate with its 95 %
    interval and the best so far, by iteration; and where in the action space SMAC looked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = history.to_pylist()
    if not rows:
        raise ValueError("no evaluation to draw")
    it = [r["iteration"] for r in rows]
    sr = [r["success_rate"] for r in rows]
    initial = [r["origin"].startswith("Initial") for r in rows]
    top = best([_score_of(r) for r in rows])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    for flag, colour, label in ((True, "tab:grey", "initial design"), (False, "tab:blue", "SMAC's proposals")):
        pick = [i for i, f in enumerate(initial) if f == flag]
        if pick:
            ax.errorbar([it[i] for i in pick], [sr[i] for i in pick],
                        yerr=[[sr[i] - rows[i]["ci_low"] for i in pick], [rows[i]["ci_high"] - sr[i] for i in pick]],
                        fmt="o", ms=4, color=colour, ecolor=colour, alpha=0.8, elinewidth=0.8, label=label)
    ax.step(it, [r["best_success_rate"] for r in rows], where="post", color="tab:red", label="best so far")
    ax.set_xlabel("evaluation")
    ax.set_ylabel(f"success rate ({rows[0]['trials_per_evaluation']} trials, 95% interval)")
    ax.set_ylim(0.0, 1.0)
    ax.legend(fontsize=8, loc="lower right")
    points = bx.scatter([r["look_ahead"] for r in rows], [r["time_budget"] for r in rows], c=sr, cmap="viridis",
                        vmin=0.0, vmax=1.0, s=36, edgecolors="k", linewidths=0.4)
    bx.plot([top.look_ahead], [top.time_budget], marker="*", ms=16, color="tab:red", mec="k", linestyle="none",
            label=f"best: T_L={top.look_ahead:g} s, T_T={top.time_budget:g} s ({top.success_rate:.2f})")
    bx.set_xlim(LOOK_AHEAD_RANGE)
    bx.set_ylim(TIME_BUDGET_RANGE)
    bx.set_xlabel("look-ahead T_L (s)")
    bx.set_ylabel("time budget T_T (s)")
    bx.legend(fontsize=8, loc="best", markerscale=0.6)
    fig.colorbar(points, ax=bx, label="success rate")
    fig.suptitle(f"BO (SMAC3) on {rows[0]['setup']}: {len(rows)} evaluations, seed {rows[0]['seed']}", fontsize=10)
    fig.text(0.01, 0.005, rows[0]["benchmark_version"], fontsize=6, color="grey")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _score_of(row: dict) -> PairScore:
    """A replayed evaluation's score, from its history row (its trials need not be read again)."""
    return PairScore(
        look_ahead=row["look_ahead"], time_budget=row["time_budget"], agent=row["agent"], n_trials=row["n_trials"],
        n_success=row["n_success"], success_rate=row["success_rate"], ci_low=row["ci_low"], ci_high=row["ci_high"],
        grasp_time_mean=row["grasp_time_mean"], grasp_time_std=row["grasp_time_std"], outcomes={},
        benchmark_version=row["benchmark_version"], clock=row["clock"], trials_file=row["trials_file"],
    )


def command(spec: BOSpec, out_dir: str | os.PathLike) -> str:
    """The command that reproduces (or resumes) this optimisation."""
    scen = f" --scenarios {spec.scenarios_dir}" if spec.scenarios_dir else ""
    return (f"dgbench tune bo --setup {spec.setup} --iterations {spec.iterations} --trials {spec.trials} "
            f"--seed {spec.seed} --initial {spec.initial_design} --out {shown_path(out_dir)}{scen}")


def protocol(spec: BOSpec):
    """The tuned file's protocol record of this optimisation."""
    from ..api.tuned import Protocol

    return Protocol(trials=spec.trials, iterations=spec.iterations, seed=spec.seed, initial_design=spec.initial_design)
