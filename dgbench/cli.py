"""The `dgbench` command line: thin click commands over the library, rich output."""

from __future__ import annotations

import os
import sys
import time
from collections import Counter
from pathlib import Path

import click
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from . import __version__
from .pipeline.clock import DEFAULT_PROFILE, PROFILES
from .scenario.format import ScenarioError
from .scenario.setups import SETUPS, SUITE_SEED


def _console(stderr: bool = False) -> Console:
    """Rich's console; piped into a file or a log it would assume 80 columns and squeeze the
    score tables, so it gets 160 there unless COLUMNS says otherwise."""
    c = Console(stderr=stderr)
    if not c.is_terminal and "COLUMNS" not in os.environ:
        c = Console(stderr=stderr, width=160)
    return c


console = _console()
err_console = _console(stderr=True)


def _fail(message: str, code: int = 2):
    from rich.markup import escape

    err_console.print(f"[bold red]error:[/] {escape(str(message))}")  # a message's [brackets] are text
    sys.exit(code)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="dgbench")
def main() -> None:
    """dgbench: a benchmark for dynamic grasping meta-controllers (UR5 + Robotiq 2F-85, PyBullet)."""


@main.command("list-scenarios")
@click.option("--dir", "directory", type=click.Path(path_type=Path), default=None, help="Scenario folder (default: the frozen suites).")
def list_scenarios(directory: Path | None) -> None:
    """The frozen setups: trials, trajectory types, obstacle counts, objects, checksum."""
    from .scenario.suites import load_setup, scenarios_dir, setup_path

    directory = directory or scenarios_dir()
    table = Table(title=f"dgbench scenario suites ({directory})")
    for col in ("setup", "trials", "trajectory types", "obstacles", "objects", "checksum"):
        table.add_column(col, justify="right" if col in ("trials", "obstacles", "objects") else "left")
    bad = 0
    for name, spec in SETUPS.items():
        if not setup_path(name, directory).exists():
            table.add_row(name, "-", "[dim]not generated[/]", "", "", "")
            continue
        try:
            s = load_setup(name, directory)
        except ScenarioError as e:
            bad += 1
            table.add_row(name, "-", f"[red]{e}[/]", "", "", "")
            continue
        kinds = Counter(t.trajectory.kind for t in s.trials)
        counts = [len(t.obstacles) for t in s.trials]
        table.add_row(
            name,
            str(len(s.trials)),
            ", ".join(f"{k} {kinds[k]}" for k in spec.kinds),
            f"{min(counts)}" if min(counts) == max(counts) else f"{min(counts)}-{max(counts)}",
            str(len({t.object for t in s.trials})),
            s.checksum[:12],
        )
    console.print(table)
    if bad:
        sys.exit(1)


@main.command("make-scenarios")
@click.option("--setup", "setups", multiple=True, type=click.Choice(list(SETUPS)), help="Setup(s) to build (default: all).")
@click.option("--seed", type=int, default=SUITE_SEED, show_default=True, help="Suite seed; another seed makes a new suite.")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None, help="Output folder (default: the frozen suites).")
@click.option("--trials", type=click.IntRange(min=1), default=None, help="Trials per setup (default: each setup's 2,000).")
@click.option("--workers", type=click.IntRange(min=1), default=None, help="Worker processes (default: all cores).")
@click.option("--check", is_flag=True, help="Regenerate in memory and compare byte for byte with the files; write nothing.")
def make_scenarios(setups, seed, out_dir, trials, workers, check) -> None:
    """Regenerates the frozen suites from their seeds, or writes a new suite elsewhere."""
    from .scenario.generate import build_suites
    from .scenario.suites import scenarios_dir

    frozen = scenarios_dir()
    out_dir = out_dir or frozen
    if not check and (seed != SUITE_SEED or trials is not None) and out_dir.resolve() == frozen.resolve():
        _fail(f"a suite with another seed or trial count would overwrite the frozen suites in {frozen}; pass --out DIR")
    setups = list(setups) or list(SETUPS)
    totals = {s: trials or SETUPS[s].n_trials for s in setups}
    t0 = time.perf_counter()
    with Progress(TextColumn("{task.description:>20}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(), console=console) as bar:
        tasks = {s: bar.add_task(s, total=totals[s]) for s in setups}
        outcomes = build_suites(setups, out_dir, seed, trials, workers, check, lambda s, n: bar.advance(tasks[s], n))
    table = Table(title=f"{'checked' if check else 'built'} in {time.perf_counter() - t0:.0f} s")
    for col in ("setup", "trials", "checksum", "status", "file"):
        table.add_column(col)
    colour = {"written": "green", "identical": "green", "differs": "red", "missing": "yellow"}
    for o in sorted(outcomes, key=lambda o: setups.index(o.setup)):
        table.add_row(o.setup, str(o.trials), o.checksum[:12], f"[{colour[o.status]}]{o.status}[/]", str(o.path))
    console.print(table)
    if any(o.status in ("differs", "missing") for o in outcomes):
        sys.exit(1)


@main.command()
@click.option("--setup", required=True, type=click.Choice(list(SETUPS)))
@click.option("--trial", "trial_id", required=True, type=click.IntRange(min=0))
@click.option("--out", "out_png", type=click.Path(path_type=Path), default=Path("scene.png"), show_default=True)
@click.option("--dir", "directory", type=click.Path(path_type=Path), default=None, help="Scenario folder (default: the frozen suites).")
@click.option("--size", type=(int, int), default=(960, 720), show_default=True, help="Image width and height in pixels.")
def show(setup, trial_id, out_png, directory, size) -> None:
    """Renders one trial headless to a PNG: robot at its start, obstacles, target, conveyor path."""
    from .scenario.suites import load_setup
    from .sim.render import render_trial

    try:
        s = load_setup(setup, directory)
    except ScenarioError as e:
        _fail(str(e))
    if trial_id >= len(s.trials):
        _fail(f"{setup} has {len(s.trials)} trials; --trial must be below that")
    render_trial(s.trials[trial_id], out_png, width=size[0], height=size[1], title=f"{setup} trial {trial_id}")
    console.print(f"wrote [bold]{out_png}[/]")


@main.command()
@click.option("--setup", type=click.Choice(list(SETUPS)), default="blocks_3_6", show_default=True)
@click.option("--reference", is_flag=True,
              help="Time the reference implementations (the paper's kind) beside the paper and fast profiles.")
def calibrate(setup, reference) -> None:
    """Measures the virtual clock's operations on this machine, beside the frozen charges."""
    if reference:
        _calibrate_reference(setup)
        return
    from .pipeline.calibration import calibrate as measure

    table = Table(title="fast cost profile: dgbench's own implementations measured here vs the frozen constants")
    for col in ("operation", "measured µs", "frozen µs", "ratio"):
        table.add_column(col, justify="left" if col == "operation" else "right")
    for m in measure(setup):
        measured = "-" if m.measured != m.measured else f"{m.measured * 1e6:.1f}"
        ratio = "-" if m.measured != m.measured else f"{m.measured / m.frozen:.2f}"
        table.add_row(m.operation, measured, f"{m.frozen * 1e6:.1f}", ratio)
    console.print(table)
    console.print("[dim]agent decision: frozen at 1 ms for every agent (the order of a small LSTM policy's forward pass), "
                  "whatever its own cost, so that agents are compared on their choices[/]")


def _calibrate_reference(setup: str) -> None:
    from .pipeline.clock import PROFILES
    from .pipeline.reference import reference_calibration

    paper, fast = PROFILES["paper"], PROFILES["fast"]
    with console.status(f"timing the reference implementations on {setup}'s first 5 trials (about a minute)"):
        rows = reference_calibration(setup)
    table = Table(title=f"reference implementations (the paper's kind) on {setup}, median per call, this machine")
    for col in ("operation", "median µs", "p10-p90 µs", "CPU µs", "paper µs", "fast µs", "n", "note"):
        table.add_column(col, justify="left" if col in ("operation", "note") else "right")
    for m in rows:
        t = m.timing
        consts = [f"{getattr(c, m.field) * 1e6:.0f}" if m.field else "" for c in (paper, fast)]
        table.add_row(t.operation, f"{t.median * 1e6:.0f}", f"{t.p10 * 1e6:.0f}-{t.p90 * 1e6:.0f}",
                      f"{t.cpu_median * 1e6:.0f}", *consts, str(t.n), m.note)
    console.print(table)
    console.print("[dim]median and p10-p90: wall time; CPU: the median of the thread's CPU time (on a loaded machine the "
                  "wall time includes waiting for a core). The profiles' constants are frozen (part of the benchmark "
                  "version); these timings show how far this machine and load are from the paper profile's calibration "
                  "(dgbench/pipeline/reference.py)[/]")


@main.command("list-agents")
def list_agents_cmd() -> None:
    """Every registered agent (built-ins and installed plugins), with where it comes from."""
    from .plugins import agent_parameters, list_agents

    table = Table(title="dgbench agents (entry-point group dgbench.agents; or --agent path/to/file.py:Class)")
    for col in ("agent", "parameters", "from"):
        table.add_column(col)
    for a in list_agents():
        if a.cls is None:
            table.add_row(a.name, "", f"[red]cannot load: {a.error}[/]")
        else:
            table.add_row(a.name, ", ".join(str(p) for p in agent_parameters(a.cls)) or "-", a.origin)
    console.print(table)


def _warn_numerics() -> None:
    from .numerics import check

    for problem in check():
        err_console.print(f"[yellow]numerics not pinned:[/] {problem}")


@main.command()
@click.option("--agent", "agent_spec", required=True, help="Agent name (see list-agents) or path/to/file.py:ClassName.")
@click.option("--setup", required=True, type=click.Choice(list(SETUPS)))
@click.option("--trials", type=click.IntRange(min=1), default=None, help="Run the first N trials (default: all).")
@click.option("--workers", type=click.IntRange(min=1), default=None, help="Worker processes (default: all cores).")
@click.option("--clock", type=click.Choice(["virtual", "wall"]), default="virtual", show_default=True)
@click.option("--cost", type=click.Choice(sorted(PROFILES)), default=DEFAULT_PROFILE, show_default=True,
              help="The virtual clock's cost profile (part of the benchmark version).")
@click.option("--param", "params", multiple=True, metavar="K=V", help="Agent parameter, repeatable.")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("results"), show_default=True)
@click.option("--scenarios", "scenarios", type=click.Path(path_type=Path), default=None, help="Scenario folder (default: the frozen suites).")
@click.option("--iterations", type=click.Choice(["full", "sample", "none"]), default="full", show_default=True,
              help="Iteration rows written: every trial's, the first 50 trials' (sample), or none. Trial rows are the "
                   "same; dgbench trace reruns a trial whose iterations are not stored.")
def run(agent_spec, setup, trials, workers, clock, cost, params, out_dir, scenarios, iterations) -> None:
    """Runs an agent on a setup's frozen trials; resumes where a previous run stopped."""
    import os

    from .agent import AgentError
    from .plugins import parse_param_args, prepare_agent
    from .runner import LocalPool, RunSpec
    from .runner import run as run_trials
    from .scenario.suites import load_setup

    try:
        spec = prepare_agent(agent_spec, parse_param_args(params))
    except (AgentError, ValueError) as e:
        _fail(str(e))
    try:
        suite = load_setup(setup, scenarios)
    except ScenarioError as e:
        _fail(str(e))
    n = min(trials or len(suite.trials), len(suite.trials))
    workers = workers or os.cpu_count() or 1
    rs = RunSpec(setup, spec, clock, str(scenarios) if scenarios else None, cost=cost, iterations=iterations)
    console.print(f"[bold]{spec.label}[/] on [bold]{setup}[/]: {n} trials, {workers} workers, {clock} clock, "
                  f"{cost} cost profile, iterations {iterations} ({spec.origin})")
    _warn_numerics()
    t0 = time.perf_counter()
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console) as bar:
        task = bar.add_task(setup, total=n, rate="")

        def on_result(out, prog):
            ran = prog.done - prog.resumed
            bar.update(task, completed=prog.done, rate=f"success {prog.successes}/{ran} ({prog.successes / max(ran, 1):.1%}), errors {prog.errors}")

        try:
            store = run_trials(rs, n, str(out_dir), LocalPool(workers), on_result)
        except KeyboardInterrupt:
            _fail("interrupted: finished trials are saved; run the same command to carry on", 130)
        except RuntimeError as e:  # WorkerStartError, or results of another benchmark version
            _fail(str(e))
    from .results.store import read_trials

    table = read_trials(store.trials_path)
    ok = sum(table.column("success").to_pylist())
    outcomes = Counter(table.column("outcome").to_pylist())
    console.print(f"{table.num_rows} trials stored in {store.trials_path} ({time.perf_counter() - t0:.0f} s this run): "
                  f"success {ok}/{table.num_rows} ({ok / max(table.num_rows, 1):.1%}); " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))
    errors = [e for e in table.column("error").to_pylist() if e]
    if errors:
        err_console.print(f"[yellow]{len(errors)} trials ended in an error; the first:[/] {errors[0].splitlines()[0]}")


@main.command()
@click.option("--results", "results_dir", type=click.Path(path_type=Path), default=Path("results"), show_default=True)
@click.option("--against", default=None, help="Paired comparison of every other agent with this one (McNemar).")
@click.option("--exclude-mismatched", is_flag=True, help="Drop runs of a minority benchmark version instead of refusing.")
@click.option("--leaderboard", type=click.Path(path_type=Path), default=Path("LEADERBOARD.md"), show_default=True)
@click.option("--plot/--no-plot", default=True, show_default=True,
              help="Also draw leaderboard.png beside the leaderboard (linked from it).")
def score(results_dir, against, exclude_mismatched, leaderboard, plot) -> None:
    """Success rates (95% Wilson interval) and grasping times per setup and agent; LEADERBOARD.md."""
    from .results.score import load_paper_table, paired, render_paired, render_scores, write_leaderboard
    from .results.score import score as score_runs
    from .results.store import ResultsError

    try:
        s = score_runs(results_dir, exclude_mismatched=exclude_mismatched)
    except ResultsError as e:
        _fail(str(e))
    render_scores(console, s)
    from .agent.tuned import leaderboard_lines

    paper = load_paper_table()
    figure = None
    if plot and s.num_rows:
        from .results.plot import draw_leaderboard

        figure = draw_leaderboard(s, leaderboard.parent / "leaderboard.png", paper)
    write_leaderboard(leaderboard, s, paper, notes=leaderboard_lines(), figure=figure.name if figure else None)
    console.print(f"wrote {results_dir / 'scores.parquet'}, {leaderboard}" + (f" and {figure}" if figure else ""))
    if against:
        try:
            render_paired(console, paired(results_dir, against, exclude_mismatched=exclude_mismatched))
        except ResultsError as e:
            _fail(str(e))



@main.command()
@click.argument("a", type=click.Path(path_type=Path))
@click.argument("b", type=click.Path(path_type=Path))
@click.option("--ignore", multiple=True, metavar="COLUMN",
              help="A column left out (repeatable), e.g. agent when a tuning cell meets the agent that ships its pair.")
@click.option("--iterations/--no-iterations", default=True, show_default=True,
              help="Also compare the iteration rows, where both runs have them.")
def diff(a, b, ignore, iterations) -> None:
    """Compares two runs row by row on their common trials (exit 1 if any field differs).

    Under the virtual clock a rerun with the same numerics reproduces every field, so this
    checks a rerun against the committed rows: dgbench diff results/S/A.parquet mine/S/A.parquet.
    """
    from .results.diff import diff_runs
    from .results.store import ResultsError

    try:
        d = diff_runs(a, b, tuple(ignore), iterations)
    except ResultsError as e:
        _fail(str(e))
    console.print(f"{len(d.common)} trials in common; {len(d.only_a)} only in {a}, {len(d.only_b)} only in {b}")
    for note in d.notes:
        err_console.print(f"[yellow]note:[/] {note}")
    if not d.common:
        _fail("no trial in common: nothing compared", 1)
    for column, cells in d.trials.items():
        t, x, y = cells[0]
        console.print(f"[red]{column}[/]: differs in {len(cells)} trials (first: trial {t}: {x!r} vs {y!r})")
    for t, na, nb in d.iteration_counts[:5]:
        console.print(f"[red]iterations[/]: trial {t} has {na} rows in {a}, {nb} in {b}")
    for column, cells in d.iterations.items():
        t, i, x, y = cells[0]
        console.print(f"[red]{column}[/] (iterations): differs in {len(cells)} rows (first: trial {t}, iteration {i}: {x!r} vs {y!r})")
    what = f"{len(d.compared)} trial columns" + (f" and {d.iteration_rows:,} iteration rows" if d.iteration_rows is not None else
                                               " (no iteration rows compared)")
    if d.identical:
        console.print(f"[green]identical[/]: {what}" + (f"; left out: {', '.join(ignore)}" if ignore else ""))
    else:
        _fail(f"the runs differ ({what} compared)", 1)


def _trace_of(run: Path, trial_id: int):
    """The stored trace, or, where the run kept no iteration rows of the trial, a rerun of it
    (checked against the stored trial row)."""
    from .rerun import rerun
    from .results.trace import IterationsNotStored, Trace, load_trace

    try:
        return load_trace(run, trial_id)
    except IterationsNotStored as e:
        with console.status(f"{e}; rerunning trial {trial_id} (a worker starts: some seconds)"):
            out = rerun(run, [trial_id])[0]
        console.print(f"{run}: trial {trial_id} rerun: its trial row equals the stored one")
        from .results.store import one_run_file

        return Trace(one_run_file(run), out.row.to_dict(), [r.to_dict() for r in out.iterations])


@main.command()
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--trial", "trial_id", type=click.IntRange(min=0), required=True, help="The trial id (within the setup's suite).")
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="PNG to write (default: trace_<setup>_<trial>.png in the current folder).")
def trace(runs, trial_id, out) -> None:
    """Draws one trial's iterations from one or more runs: the meta-parameters chosen, the plans, the distances.

    E.g. dgbench trace results/household/grid_search.parquet results/household/online_ik.parquet --trial 3
    """
    from .results.store import ResultsError
    from .results.trace import draw_trace

    try:
        traces = [_trace_of(r, trial_id) for r in runs]
    except ResultsError as e:
        _fail(str(e))
    setups = sorted({t.trial["setup"] for t in traces})
    if len(setups) > 1:
        _fail(f"the runs are of different setups ({', '.join(setups)}): a trial id names one trial of one setup")
    path = draw_trace(traces, out or Path(f"trace_{setups[0]}_{trial_id}.png"))
    for t in traces:
        tr = t.trial
        console.print(f"{t.label}: {tr['outcome']}, {tr['iterations']} iterations, episode {tr['episode_time']:.2f} s"
                      + (f", grasped at {tr['grasp_time']:.2f} s" if tr["success"] else ""))
    console.print(f"wrote {path}")

@main.command()
@click.argument("run", type=click.Path(path_type=Path))
@click.option("--trial", "trial_id", type=click.IntRange(min=0), required=True, help="The trial id (within the setup's suite).")
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="GIF to write (default: replay_<setup>_<agent>_<trial>.gif in the current folder).")
@click.option("--size", type=(int, int), default=(480, 360), show_default=True, help="Width and height in pixels.")
@click.option("--every", type=click.IntRange(min=1), default=2, show_default=True,
              help="Render every n-th camera frame (16 Hz / n; the GIF plays in simulated time).")
def replay(run, trial_id, out, size, every) -> None:
    """Reruns one trial of a run headless and renders it as a GIF: the scene, the predicted pose,
    the planned path and the meta-parameters of each iteration.

    E.g. dgbench replay results/cluttered_household/grid_search.parquet --trial 3 --out episode.gif
    """
    from .replay import ReplayOptions
    from .replay import replay as replay_trial
    from .results.store import ResultsError

    try:
        options = ReplayOptions(size[0], size[1], every)
    except ValueError as e:
        _fail(str(e))
    if out is None:
        out = Path(f"replay_{run.parent.name}_{run.name.removesuffix('.parquet')}_{trial_id}.gif")
    t0 = time.perf_counter()
    try:
        with console.status(f"rerunning and rendering trial {trial_id} of {run} (a worker starts, then about a second "
                            "per simulated second)"):
            result = replay_trial(run, trial_id, out, options)
    except ResultsError as e:
        _fail(str(e))
    tr = result.trial
    console.print(f"trial {trial_id}: {tr['outcome']}" + (f" at {tr['grasp_time']:.2f} s" if tr["success"] else "")
                  + "; the rerun's trial row equals the stored one")
    console.print(f"wrote {result.path} ({result.frames} frames, {result.path.stat().st_size / 1e6:.2f} MB, "
                  f"{time.perf_counter() - t0:.0f} s)")


@main.group()
def sweep() -> None:
    """The paper's sweeps: success against the number of obstacles, and around the tuned pair (Fig. 5)."""


def _run_sweep(points, trials, workers, out_dir) -> None:
    import os

    from .sweeps import run_points

    workers = workers or os.cpu_count() or 1
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console) as bar:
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
    from .results.store import ResultsError
    from .results.sweep_plot import draw_obstacles
    from .sweeps import obstacle_points, summary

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


@sweep.command("fig5")
@click.option("--setup", type=click.Choice(list(SETUPS)), default="blocks_3_6", show_default=True)
@click.option("--at", "centre", type=(float, float), default=None, metavar="T_L T_T",
              help="The pair swept around (default: the grid search's tuned pair).")
@_sweep_trials
@_sweep_workers
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None,
              help="Results folder of the runs (default: results/sweeps/fig5; they go to its <setup>/).")
@click.option("--figure", type=click.Path(path_type=Path), default=None, help="PNG (default: docs/fig5_<setup>.png).")
@click.option("--with", "others_dir", type=click.Path(path_type=Path), default=None,
              help="A results folder whose other agents on the setup (e.g. the meta-controllers) are drawn as lines.")
@_sweep_plot_only
def sweep_fig5(setup, centre, trials, workers, out_dir, figure, others_dir, plot_only) -> None:
    """One meta-parameter at the tuned pair, the other varied (fixed runs, resumable), success and grasping time."""
    from .agent.tuned import TunedFileError
    from .results.score import score as score_runs
    from .results.store import ResultsError
    from .results.sweep_plot import draw_fig5
    from .sweeps import fig5_points, summary, tuned_centre

    try:
        centre = tuple(centre) if centre else tuned_centre()
    except TunedFileError as e:
        _fail(f"{e}; or give the pair with --at T_L T_T")
    out_dir = out_dir or Path("results/sweeps/fig5")
    if not plot_only:
        console.print(f"[bold]fixed pairs around T_L = {centre[0]:g} s, T_T = {centre[1]:g} s[/] on [bold]{setup}[/], "
                      f"{trials} trials each, runs in {out_dir / setup}")
        _run_sweep(fig5_points(setup, centre), trials, workers, out_dir)
    try:
        table = summary(out_dir)
        others = score_runs(others_dir, write=False) if others_dir else None
        if others is not None:
            others = others.filter(_not_fixed(others))
        path = draw_fig5(table, setup, centre, figure or Path(f"docs/fig5_{setup}.png"), others)
    except (ResultsError, ValueError) as e:
        _fail(str(e))
    console.print(f"wrote {path}")


def _not_fixed(table):
    import pyarrow as pa

    return pa.array([not a.startswith("fixed_") for a in table.column("agent").to_pylist()])


# ---------------------------------------------------------------- learned components


@main.group()
def train() -> None:
    """Trains the learned components (the object pose predictor)."""


@train.command("predictor")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the initialisation, batch order and noise.")
@click.option("--epochs", type=click.IntRange(min=1), default=None, help="Epochs (default: the shipped weights' count).")
@click.option("--trajectories", type=click.IntRange(min=1), default=None,
              help="Training trajectories per trajectory type (default: the shipped weights' count).")
@click.option("--out", "out", type=click.Path(path_type=Path), default=Path("build/predictor/predictor_mlp.npz"), show_default=True,
              help="Weights file; a JSON record is written beside it. Ship with --out dgbench/data/predictor_mlp.npz.")
@click.option("--checkpoints", type=click.Path(path_type=Path), default=Path("build/predictor/checkpoints"), show_default=True,
              help="Checkpoint folder (ignored by git).")
@click.option("--resume", is_flag=True, help="Continue from the checkpoint of an interrupted run with the same options.")
def train_predictor(seed, epochs, trajectories, out, checkpoints, resume) -> None:
    """Trains the MLP pose predictor on trajectories from the training seed space."""
    from dataclasses import replace

    from .learning.predictor_train import CheckpointError, TrainConfig, export
    from .learning.predictor_train import train as run_training

    base = TrainConfig()
    config = replace(base, seed=seed, epochs=epochs or base.epochs,
                     train=replace(base.train, trajectories_per_kind=trajectories or base.train.trajectories_per_kind))
    command = (f"dgbench train predictor --seed {seed} --epochs {config.epochs} "
               f"--trajectories {config.train.trajectories_per_kind} --out {out}")
    console.print(f"[bold]pose predictor[/]: {config.train.n_histories:,} training histories x {config.train.horizons_per_history} horizons, "
                  f"{config.epochs} epochs, seed {seed}, checkpoints in {checkpoints}")
    with Progress(TextColumn("{task.description:>10}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console) as bar:
        data_task = bar.add_task("data", total=None, info="")
        step_task = bar.add_task("training", total=None, info="")

        def on_data(done, total):
            bar.update(data_task, completed=done, total=total)

        def on_step(step, total, loss):
            if step % 20 == 0 or step == total:
                bar.update(step_task, completed=step, total=total, info=f"loss {loss:.2f}")

        def on_epoch(r):
            bar.console.print(f"epoch {r.epoch:3d}: train loss {r.train_loss:.3f}, val position error {r.val_position_cm:.3f} cm, "
                              f"val yaw error {r.val_yaw_rad:.4f} rad ({r.seconds:.0f} s)")

        try:
            result = run_training(config, checkpoints, resume, on_data, on_step, on_epoch)
        except CheckpointError as e:
            _fail(str(e))
        except KeyboardInterrupt:
            _fail(f"interrupted: the last finished epoch is in {checkpoints}; add --resume to carry on", 130)
    weights, record = export(result, out, command)
    console.print(f"wrote [bold]{weights}[/] and {record} in {result.wall_seconds:.0f} s")



@train.command("mc")
@click.option("--variant", required=True, type=click.Choice(["t", "l", "tl"]),
              help="tl: MC(T+L), both; t: MC(T), time budget only; l: MC(L), look-ahead only.")
@click.option("--episodes", required=True, type=click.IntRange(min=1), help="Finished episodes to reach (counting a resumed run's).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True, help="Environment worker processes.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", "out", type=click.Path(path_type=Path), default=None,
              help="Run folder (default: results/training/mc_<variant>/seed_<S>/); resumes from its checkpoint.")
@click.option("--fixed-look-ahead", type=float, default=None, help="MC(T)'s fixed T_L, s (default: the grid search's tuned pair).")
@click.option("--fixed-time-budget", type=float, default=None, help="MC(L)'s fixed T_T, s (default: the grid search's tuned pair).")
@click.option("--n-steps", type=click.IntRange(min=2), default=None, help="PPO steps per worker per rollout (default 512).")
@click.option("--max-steps", type=click.IntRange(min=1), default=None, help="Also stop at this many environment steps in all.")
@click.option("--std-every", type=click.IntRange(min=1), default=None,
              help="Episodes per 0.05 step of the action std (default: the paper's 5,000; a resumed run keeps its own).")
def train_mc(variant, episodes, workers, seed, out, fixed_look_ahead, fixed_time_budget, n_steps, max_steps, std_every) -> None:
    """Trains the PPO meta-controller (paper: LSTM actor and critic, scheduled std, gamma 0.95)."""
    from .learning.mc_train import TrainConfig, TrainingError
    from .learning.mc_train import train as run_training

    fixed = {k: v for k, v in (("look_ahead", fixed_look_ahead), ("time_budget", fixed_time_budget)) if v is not None}
    try:
        config = TrainConfig(variant, episodes, workers, seed, out, fixed, n_steps=n_steps,
                             batch_size=min(64, n_steps * workers) if n_steps else None, max_steps=max_steps,
                             std_every=std_every)
        console.print(f"[bold]mc_{variant}[/] seed {seed}: {episodes:,} episodes, {workers} worker(s) -> {config.folder}")
        result = run_training(config, lambda r: console.print(
            f"episode {r['episode']:6d}: {r['outcome']:<18} {r['steps']:4d} steps, std {r['std']:.2f}") if r["episode"] % 10 == 0 else None)
    except TrainingError as e:
        _fail(str(e))
    resumed = f", resumed from step {result.resumed_from:,}" if result.resumed_from else ""
    rate = (f"success over the last {min(result.episodes, 1000):,}: {result.success_rate:.1%}" if result.episodes
            else "no episode finished yet")
    console.print(f"{result.episodes:,} episodes, {result.steps:,} steps{resumed}; {rate}. "
                  f"Checkpoint, log and curve in {result.folder}")

@train.command("export-mc")
@click.option("--checkpoint", required=True, type=click.Path(path_type=Path, exists=True, dir_okay=False),
              help="A checkpoint.zip or snapshot of `dgbench train mc`.")
@click.option("--out", "out", type=click.Path(path_type=Path), default=None,
              help="Default: the package's dgbench/data/mc/<variant>.zip, which the mc agents load.")
def train_export_mc(checkpoint, out) -> None:
    """Ships a trained meta-controller: a slim copy (weights and record, no optimizer state)."""
    from .learning.mc_train import TrainingError, export_actor, read_meta

    try:
        meta = read_meta(checkpoint)
    except (TrainingError, OSError, ValueError) as e:
        _fail(str(e))
    out = out or Path(__file__).parent / "data" / "mc" / f"{meta['variant']}.zip"
    path = export_actor(checkpoint, out, {"exported_from": str(checkpoint)})
    console.print(f"wrote [bold]{path}[/] ({path.stat().st_size / 1e3:.0f} kB): mc_{meta['variant']} after "
                  f"{meta['episodes']:,} episodes, {meta['steps']:,} steps")


@main.group("eval")
def eval_group() -> None:
    """Evaluates the learned components against their baselines."""


@eval_group.command("predictor")
@click.option("--weights", type=click.Path(path_type=Path), default=None, help="Weights file (default: the shipped ones).")
@click.option("--cases", type=click.IntRange(min=1), default=500, show_default=True, help="Evaluation cases per trajectory type.")
@click.option("--seed", type=int, default=0, show_default=True, help="Evaluation seed (eval seed space).")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("results/predictor"), show_default=True)
@click.option("--plot", "plot_path", type=click.Path(path_type=Path), default=Path("docs/predictor_error.png"), show_default=True)
def eval_predictor(weights, cases, seed, out_dir, plot_path) -> None:
    """Position error vs look-ahead per trajectory type (MLP, constant velocity, Kalman), plot, timings."""
    from .learning.predictor_eval import TABLE_LOOK_AHEADS, evaluate, write
    from .pipeline.learned_predictor import MLPWeights, WeightsError, shipped_weights_path

    path = weights or shipped_weights_path()
    try:
        w = MLPWeights.load(path)
    except WeightsError as e:
        _fail(str(e))
    with console.status(f"evaluating on {cases} cases per trajectory type ..."):
        report = evaluate(w, cases, seed)
    command = f"dgbench eval predictor --cases {cases} --seed {seed} --out {out_dir} --plot {plot_path}" + (f" --weights {weights}" if weights else "")
    import hashlib

    shown = str(weights) if weights else f"shipped (dgbench/data/{path.name})"
    paths = write(report, out_dir, plot_path, {"weights": shown, "weights_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                                              "command": command})
    rows = {(r.predictor, r.kind, r.look_ahead): r for r in report.rows}
    names = ("mlp", "constant_velocity", "kalman")
    for kind in dict.fromkeys(r.kind for r in report.rows):
        table = Table(title=f"{kind}: position error (cm), mean and 90th percentile")
        table.add_column("look-ahead", justify="right")
        for name, short in zip(names, ("MLP", "const. vel.", "Kalman")):
            table.add_column(f"{short} mean", justify="right")
            table.add_column("p90", justify="right", style="dim")
        for la in TABLE_LOOK_AHEADS:
            cells = [f"{v:.1f}" for name in names for v in (rows[(name, kind, la)].mean_mm / 10, rows[(name, kind, la)].p90_mm / 10)]
            table.add_row(f"{la:.0f} s", *cells)
        console.print(table)
    timing = Table(title="inference time per call (µs)")
    for col in ("predictor", "1 look-ahead", "81 look-aheads (0-8 s)"):
        timing.add_column(col, justify="left" if col == "predictor" else "right")
    for t in report.timings:
        timing.add_row(t.predictor, f"{t.per_call_us:.0f}", f"{t.full_range_us:.0f}")
    console.print(timing)
    verdict = "[green]met[/]" if report.goal["all_met"] else "[red]not met[/]"
    console.print(f"goal (MLP below constant velocity at every look-ahead >= 2 s; no worse on linear): {verdict}  "
                  + ", ".join(f"{k} worst MLP/CV {v['worst_ratio_mlp_over_cv']:.2f}" for k, v in report.goal.items() if k != "all_met"))
    console.print("wrote " + ", ".join(str(p) for p in paths) + f" ({report.seconds:.0f} s)")


# ---------------------------------------------------------------- tuning the fixed baselines


@main.group()
def tune() -> None:
    """Tunes the fixed baselines (grid search, BO) and writes the files their agents read."""


def _tuned_default(method: str) -> Path:
    from .agent.tuned import default_path

    return default_path(method)


def _may_replace(path: Path, protocol, force: bool) -> None:
    from .agent.tuned import TunedFileError, check_replace

    try:
        check_replace(path, protocol, force)
    except TunedFileError as e:
        _fail(str(e))


def _write_tuned(record, path: Path, force: bool) -> None:
    from .agent.tuned import protocol_text, write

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
    import os

    from .tuning.grid import GridSpec, protocol, read_grid, run_grid, to_tuned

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
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console) as bar:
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
    _write_tuned(to_tuned(spec, result, out_dir), tuned_path, force)


def _print_neighbours(path: Path) -> None:
    import pyarrow.parquet as pq

    table = Table(title=f"the best pair against its neighbours, paired on the same trials ({path})")
    for col in ("T_L", "T_T", "n", "neighbour", "best", "b", "c", "McNemar p"):
        table.add_column(col, justify="right")
    for r in pq.read_table(path).to_pylist():
        table.add_row(f"{r['look_ahead']:g}", f"{r['time_budget']:g}", str(r["n_trials"]), f"{r['success_rate']:.3f}",
                      f"{r['best_success_rate']:.3f}", str(r["b"]), str(r["c"]),
                      f"[bold]{r['mcnemar_p']:.3g}[/]" if r["mcnemar_p"] < 0.05 else f"{r['mcnemar_p']:.3g}")
    console.print(table)
    console.print("[dim]b: trials the best pair grasped and the neighbour did not; c: the reverse[/]")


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
    import os

    from .agent.tuned import Protocol
    from .tuning.bo import BOSpec, run_bo, to_tuned

    spec = BOSpec(setup, iterations, trials, seed, initial, scenarios_dir=str(scenarios) if scenarios else None)
    out_dir = out_dir or Path("results/tuning/bo") / setup
    tuned_path = tuned_path or _tuned_default("bo")
    _may_replace(tuned_path, Protocol(trials=trials, iterations=iterations), force)
    workers = workers or os.cpu_count() or 1
    console.print(f"[bold]BO (SMAC3)[/] on [bold]{setup}[/]: {iterations} iterations x {trials} trials, seed {seed}, "
                  f"{spec.initial_design} initial, {workers} workers, runs in {out_dir / 'runs'}")
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console) as bar:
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
    _write_tuned(to_tuned(spec, result, out_dir), tuned_path, force)


if __name__ == "__main__":
    main()
