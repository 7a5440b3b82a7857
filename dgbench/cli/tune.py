"""Tuning the fixed baselines: tune grid, tune bo."""

from __future__ import annotations

import os
from pathlib import Path

import click
from rich.table import Table

from ..scenario.format import ScenarioError
from ..scenario.setups import SETUPS
from .app import _fail, console, main
from .progress import progress_bar


@main.group()
def tune() -> None:
    """Tunes the fixed baselines (grid search, BO) and writes the files their agents read."""


def _tuned_default(method: str) -> Path:
    from ..api.tuned import default_path

    return default_path(method)


def _may_replace(path: Path, protocol, force: bool) -> None:
    from ..api.tuned import TunedFileError
    from ..tuning.tuned_file import check_replace

    try:
        check_replace(path, protocol, force)
    except TunedFileError as e:
        _fail(str(e))


def _write_tuned(record, path: Path, force: bool) -> None:
    from ..api.tuned import protocol_text
    from ..tuning.tuned_file import write

    _may_replace(path, record.protocol, force)
    write(record, path)
    o = record.objective
    console.print(f"best pair: [bold]T_L = {record.look_ahead:g} s, T_T = {record.time_budget:g} s[/] "
                  f"(success rate {o.value:.3f} [{o.ci_low:.3f}, {o.ci_high:.3f}] over {o.n_trials} trials); "
                  f"{protocol_text(record.method, record.protocol)}")
    console.print(f"wrote [bold]{path}[/] (read by the {record.method} agent)")


_tune_setup = click.option("--setup", type=click.Choice(list(SETUPS)), default="blocks_3_6", show_default=True)
_tune_workers = click.option("--workers", type=click.IntRange(min=1), default=None, help="Worker processes (default: all cores).")
_tune_scenarios = click.option("--scenarios", "scenarios", type=click.Path(path_type=Path), default=None,
                               help="Scenario folder (default: the frozen suites).")
_tune_force = click.option("--force", is_flag=True, help="Replace a tuned file made with more trials than this run.")


@tune.command("grid")
@_tune_setup
@click.option("--values", type=click.IntRange(min=1), default=8, show_default=True, help="Values per axis (k·max/n, k = 1..n).")
@click.option("--trials", type=click.IntRange(min=1), default=2000, show_default=True, help="Trials per pair (the first N).")
@_tune_workers
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None,
              help="Runs, grid.parquet and heatmaps (default: results/tuning/grid/<setup>).")
@click.option("--tuned", "tuned_path", type=click.Path(path_type=Path), default=None,
              help="Best-pair file (default: dgbench/data/tuned/grid_search.json).")
@_tune_scenarios
@_tune_force
@click.option("--refine", is_flag=True,
              help="Second stage: a finer grid at half the step around the coarse grid's best pair (grid.parquet in --out).")
@click.option("--fine", type=click.IntRange(min=2), default=5, show_default=True, help="--refine's values per axis.")
def tune_grid(setup, values, trials, workers, out_dir, tuned_path, scenarios, force, refine, fine) -> None:
    """Evaluates values x values fixed pairs through the runner (resumable); parquet, heatmaps, best pair;
    with --refine, a finer grid around the best pair, re-using the stored neighbours."""

    from ..tuning.grid import GridSpec, command, protocol, read_grid, run_grid
    from ..tuning.tuned_file import tuned_record

    out_dir = out_dir or Path("results/tuning/grid") / setup
    centre = None
    if refine:
        try:
            coarse = [r for r in read_grid(out_dir).to_pylist() if r["best"]][0]
        except RuntimeError as e:
            _fail(str(e))
        if coarse["n_trials"] != trials or coarse["setup"] != setup:
            _fail(f"{out_dir / 'grid.parquet'} is a grid of {coarse['n_trials']} trials per pair on {coarse['setup']}: "
                  "refine it with the same --setup and --trials")
        centre = (coarse["look_ahead"], coarse["time_budget"])
    spec = GridSpec(setup, values, trials, scenarios_dir=str(scenarios) if scenarios else None, centre=centre, fine=fine)
    tuned_path = tuned_path or _tuned_default("grid_search")
    _may_replace(tuned_path, protocol(spec), force)  # before hours of work, not after
    workers = workers or os.cpu_count() or 1
    n = len(spec.pairs())
    stage = "" if centre is None else f" (second stage, around T_L={centre[0]:g} s, T_T={centre[1]:g} s)"
    console.print(f"[bold]grid search[/]{stage} on [bold]{setup}[/]: {n} pairs x {trials} trials, {workers} workers, "
                  f"runs in {out_dir / 'runs'}")
    with progress_bar() as bar:
        all_task = bar.add_task("all pairs", total=n * trials, info="")
        pair_task = bar.add_task("pair", total=trials, info="")

        def on_progress(p):
            bar.update(all_task, completed=p.done, info=f"pair {p.index + 1}/{p.n_pairs}")
            bar.update(pair_task, completed=p.pair_done, description=f"T_L={p.pair[0]:g} T_T={p.pair[1]:g}",
                       info=f"success {p.pair_successes} (this run)")

        try:
            result = run_grid(spec, out_dir, workers, on_progress)
        except KeyboardInterrupt:
            _fail("interrupted: finished trials are saved; run the same command to carry on", 130)
        except (RuntimeError, ScenarioError) as e:
            _fail(str(e))
    console.print(f"wrote {result.summary_path}, " + ", ".join(str(p) for p in result.heatmaps))
    _print_neighbours(out_dir / f"{spec.stem}_neighbours.parquet")
    record = tuned_record("grid_search", spec.setup, result.best, protocol(spec), spec.clock, command(spec, out_dir),
                          result.summary_path)
    _write_tuned(record, tuned_path, force)


def _print_neighbours(path: Path) -> None:
    import pyarrow.parquet as pq

    table = Table(title=f"the best pair against its neighbours, paired on the same trials ({path})")
    for col in ("T_L", "T_T", "n", "neighbour", "best", "only best succeeded", "only neighbour succeeded", "McNemar p"):
        table.add_column(col, justify="right")
    for r in pq.read_table(path).to_pylist():
        table.add_row(f"{r['look_ahead']:g}", f"{r['time_budget']:g}", str(r["n_trials"]), f"{r['success_rate']:.3f}",
                      f"{r['best_success_rate']:.3f}", str(r["b"]), str(r["c"]),
                      f"[bold]{r['mcnemar_p']:.3g}[/]" if r["mcnemar_p"] < 0.05 else f"{r['mcnemar_p']:.3g}")
    console.print(table)


@tune.command("bo")
@_tune_setup
@click.option("--iterations", type=click.IntRange(min=1), default=300, show_default=True, help="Evaluations.")
@click.option("--trials", type=click.IntRange(min=1), default=1000, show_default=True, help="Trials per evaluation (the first N).")
@click.option("--seed", type=int, default=0, show_default=True, help="SMAC's seed.")
@click.option("--initial", type=click.IntRange(min=1), default=None,
              help="Sobol configurations first (default: min(20, iterations / 4)); keep it to extend a run.")
@_tune_workers
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None,
              help="Runs and history.parquet (default: results/tuning/bo/<setup>).")
@click.option("--tuned", "tuned_path", type=click.Path(path_type=Path), default=None,
              help="Best-pair file (default: dgbench/data/tuned/bo.json).")
@_tune_scenarios
@_tune_force
def tune_bo(setup, iterations, trials, seed, initial, workers, out_dir, tuned_path, scenarios, force) -> None:
    """SMAC3 (random forest, expected improvement) over the action space; history, best pair (resumable)."""

    from ..tuning.bo import BOSpec, command, protocol, run_bo
    from ..tuning.tuned_file import tuned_record

    spec = BOSpec(setup, iterations, trials, seed, initial, scenarios_dir=str(scenarios) if scenarios else None)
    out_dir = out_dir or Path("results/tuning/bo") / setup
    tuned_path = tuned_path or _tuned_default("bo")
    _may_replace(tuned_path, protocol(spec), force)
    workers = workers or os.cpu_count() or 1
    console.print(f"[bold]BO (SMAC3)[/] on [bold]{setup}[/]: {iterations} iterations x {trials} trials, seed {seed}, "
                  f"{spec.initial_design} initial, {workers} workers, runs in {out_dir / 'runs'}")
    with progress_bar() as bar:
        it_task = bar.add_task("iterations", total=iterations, info="")
        trial_task = bar.add_task("evaluation", total=trials, info="")

        def on_progress(p):
            best = "" if p.best_success_rate is None else f"best so far {p.best_success_rate:.3f}"
            replay = f" ({p.replayed} replayed)" if p.replayed else ""
            bar.update(it_task, completed=p.iteration, info=best + replay)
            bar.update(trial_task, completed=p.trials_done, description=f"T_L={p.pair[0]:g} T_T={p.pair[1]:g}")

        try:
            result = run_bo(spec, out_dir, workers, on_progress)
        except KeyboardInterrupt:
            _fail("interrupted: the history and finished trials are saved; run the same command to carry on", 130)
        except (RuntimeError, ScenarioError) as e:  # HistoryError, WorkerStartError, another benchmark version
            _fail(str(e))
        bar.update(it_task, completed=iterations)
    console.print(f"wrote {result.history_path}" + (f" and {result.plot_path}" if result.plot_path else ""))
    record = tuned_record("bo", spec.setup, result.best, protocol(spec), spec.clock, command(spec, out_dir), result.history_path)
    _write_tuned(record, tuned_path, force)
