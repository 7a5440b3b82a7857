"""The paper's sweeps: sweep obstacles, sweep params (``sweep fig5``, its old name, kept hidden for a release)."""

from __future__ import annotations

import os
from pathlib import Path

import click
from rich.table import Table

from ..scenario.format import ScenarioError
from ..scenario.setups import SETUPS
from .app import _fail, console, err_console, main
from .progress import progress_bar


@main.group()
def sweep() -> None:
    """The paper's sweeps: success against the number of obstacles, and each meta-parameter around the tuned pair."""


def _run_sweep(points, trials, workers, out_dir) -> None:

    from ..sweeps import run_points

    workers = workers or os.cpu_count() or 1
    with progress_bar() as bar:
        task = bar.add_task("point", total=trials, info="")

        def on_progress(p):
            params = " ".join(f"{k}={v:g}" for k, v in p.point.params)
            bar.update(task, completed=p.done, total=p.trials, description=f"{p.point.agent} {params} on {p.point.setup}",
                       info=f"point {p.index + 1}/{p.n_points}")

        try:
            run_points(points, trials, out_dir, workers, on_progress)
        except KeyboardInterrupt:
            _fail("interrupted: finished trials are saved; run the same command to carry on", 130)
        except (RuntimeError, ScenarioError) as e:
            _fail(str(e))


_sweep_trials = click.option("--trials", type=click.IntRange(min=1), default=500, show_default=True,
                             help="Trials per point (the first N of each setup).")
_sweep_workers = click.option("--workers", type=click.IntRange(min=1), default=None, help="Worker processes (default: all cores).")
_sweep_plot_only = click.option("--plot-only", is_flag=True, help="Draw from the stored runs; run nothing.")


@sweep.command("obstacles")
@click.option("--agent", "agents", multiple=True, default=("grid_search", "random"), show_default=True,
              help="Agent (repeatable), with its default parameters.")
@_sweep_trials
@_sweep_workers
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("results/sweeps/obstacles"), show_default=True)
@click.option("--figure", type=click.Path(path_type=Path), default=Path("docs/obstacles.png"), show_default=True)
@_sweep_plot_only
def sweep_obstacles(agents, trials, workers, out_dir, figure, plot_only) -> None:
    """Each agent on blocks_0 ... blocks_9 (resumable), then success against the number of obstacles."""
    from ..results.store import ResultsError
    from ..results.sweep_plot import draw_obstacles
    from ..sweeps import obstacle_points, summary

    if not plot_only:
        _run_sweep(obstacle_points(list(agents)), trials, workers, out_dir)
    try:
        table = summary(out_dir)
        path = draw_obstacles(table, figure)
    except (ResultsError, ValueError) as e:
        _fail(str(e))
    t = Table(title=f"success rate by number of obstacles ({out_dir})")
    for col in ("setup", "agent", "n", "success [95% CI]", "grasp time (s)"):
        t.add_column(col)
    for r in table.to_pylist():
        gt = "-" if r["grasp_time_mean"] is None else f"{r['grasp_time_mean']:.2f}"
        t.add_row(r["setup"], r["agent"], str(r["n_trials"]), f"{r['success_rate']:.3f} [{r['ci_low']:.3f}, {r['ci_high']:.3f}]", gt)
    console.print(t)
    console.print(f"wrote {path}")


@sweep.command("params")
@click.option("--setup", type=click.Choice(list(SETUPS)), default="blocks_3_6", show_default=True)
@click.option("--at", "centre", type=(float, float), default=None, metavar="T_L T_T",
              help="The pair swept around (default: the grid search's tuned pair).")
@_sweep_trials
@_sweep_workers
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None,
              help="Results folder of the runs (default: results/sweeps/fig5; they go to its <setup>/).")
@click.option("--figure", type=click.Path(path_type=Path), default=None, help="PNG (default: docs/fig5_<setup>.png).")
@click.option("--with", "others_dir", type=click.Path(path_type=Path), default=None,
              help="A results folder whose other agents on the setup (e.g. the meta-controllers) are drawn as lines, "
                   "scored on the same first --trials trials as the points.")
@_sweep_plot_only
def sweep_params(setup, centre, trials, workers, out_dir, figure, others_dir, plot_only) -> None:
    """Each meta-parameter swept around the tuned pair: the budget at the tuned look-ahead, then the look-ahead at
    the tuned budget (fixed runs, resumable); success and grasping time (the paper's Fig. 5)."""
    from ..api.tuned import TunedFileError
    from ..results.store import ResultsError
    from ..results.sweep_plot import draw_param_sweep
    from ..sweeps import others_on_first, param_sweep_points, summary, tuned_centre

    try:
        centre = tuple(centre) if centre else tuned_centre()
    except TunedFileError as e:
        _fail(f"{e}; or give the pair with --at T_L T_T")
    out_dir = out_dir or Path("results/sweeps/fig5")
    if not plot_only:
        console.print(f"[bold]fixed pairs around T_L = {centre[0]:g} s, T_T = {centre[1]:g} s[/] on [bold]{setup}[/], "
                      f"{trials} trials each, runs in {out_dir / setup}")
        _run_sweep(param_sweep_points(setup, centre), trials, workers, out_dir)
    try:
        table = summary(out_dir)
        others = others_on_first(others_dir, setup, trials) if others_dir else None
        path = draw_param_sweep(table, setup, centre, figure or Path(f"docs/fig5_{setup}.png"), others)
    except (ResultsError, ValueError) as e:
        _fail(str(e))
    t = Table(title=f"fixed pairs around ({centre[0]:g} s, {centre[1]:g} s) on {setup} ({out_dir / setup})")
    for col in ("agent", "T_L (s)", "T_T (s)", "n", "success [95% CI]", "grasp time (s)"):
        t.add_column(col)
    rows = [r for r in table.to_pylist() if r["setup"] == setup and r["look_ahead"] is not None]
    rows.sort(key=lambda r: (r["look_ahead"] != centre[0], r["look_ahead"], r["time_budget"]))
    for r in rows + (others.to_pylist() if others is not None else []):
        fixed = r.get("look_ahead") is not None
        gt = "-" if r["grasp_time_mean"] is None else f"{r['grasp_time_mean']:.2f}"
        t.add_row("fixed" if fixed else r["agent"], f"{r['look_ahead']:g}" if fixed else "-",
                  f"{r['time_budget']:g}" if fixed else "-", str(r["n_trials"]),
                  f"{r['success_rate']:.3f} [{r['ci_low']:.3f}, {r['ci_high']:.3f}]", gt)
    console.print(t)
    console.print(f"wrote {path}")



def _fig5(**kwargs) -> None:
    err_console.print("note: `dgbench sweep fig5` is now `dgbench sweep params`; the old name goes in the next release")
    sweep_params.callback(**kwargs)


# The name up to 0.3, kept for one release: the same options and the same run, hidden from the help.
sweep.add_command(click.Command("fig5", params=sweep_params.params, callback=_fig5, hidden=True,
                                help="Deprecated name of `dgbench sweep params`."))
