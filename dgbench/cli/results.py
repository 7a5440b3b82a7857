"""Reading results: score, diff, trace, replay."""

from __future__ import annotations

import time
from pathlib import Path

import click

from .app import _fail, console, err_console, main


@main.command()
@click.option("--results", "results_dir", type=click.Path(path_type=Path), default=Path("results"), show_default=True)
@click.option("--against", default=None, help="Paired comparison of every other agent with this one (McNemar).")
@click.option("--exclude-mismatched", is_flag=True, help="Drop runs of a minority benchmark version instead of refusing.")
@click.option("--leaderboard", type=click.Path(path_type=Path), default=None,
              help="Where LEADERBOARD.md goes (default: beside the results it scores: ./LEADERBOARD.md for results/, "
                   "else inside the --results folder).")
@click.option("--plot/--no-plot", default=True, show_default=True,
              help="Also draw leaderboard.png beside the leaderboard (linked from it).")
def score(results_dir, against, exclude_mismatched, leaderboard, plot) -> None:
    """Success rates (95% Wilson interval) and grasping times per setup and agent; LEADERBOARD.md."""
    from ..results.leaderboard import load_paper_table, write_leaderboard
    from ..results.score import paired, render_paired, render_scores

    if leaderboard is None:  # never the repository's own leaderboard for another folder's results
        leaderboard = results_dir.parent / "LEADERBOARD.md" if results_dir.name == "results" else results_dir / "LEADERBOARD.md"
    from ..results.score import score as score_runs
    from ..results.store import ResultsError

    wrote_scores = True
    try:
        try:
            s = score_runs(results_dir, exclude_mismatched=exclude_mismatched)
        except OSError as e:  # a read-only results folder: score it, keep scores.parquet out of it
            s = score_runs(results_dir, exclude_mismatched=exclude_mismatched, write=False)
            wrote_scores = False
            err_console.print(f"[yellow]note:[/] cannot write {results_dir / 'scores.parquet'} ({e.strerror or e}); "
                              "scored without it")
    except ResultsError as e:
        _fail(str(e))
    render_scores(console, s)
    from ..api.tuned import METHODS, default_path
    from ..learning.mc_record import leaderboard_notes

    pairs = None
    if against:
        try:
            pairs = paired(results_dir, against, exclude_mismatched=exclude_mismatched)
        except ResultsError as e:
            _fail(str(e))

    paper = load_paper_table()
    figure = None
    from ..results.plot import draw_leaderboard

    try:
        if plot and s.num_rows:
            figure = draw_leaderboard(s, leaderboard.parent / "leaderboard.png", paper)
        write_leaderboard(leaderboard, s, paper, tuned={m: default_path(m) for m in METHODS}, trained=leaderboard_notes(),
                          figure=figure.name if figure else None, paired_table=pairs)
    except OSError as e:
        _fail(f"cannot write the leaderboard at {leaderboard} ({e.strerror or e}); pass --leaderboard elsewhere")
    wrote = ([str(results_dir / "scores.parquet")] if wrote_scores else []) + [str(leaderboard)]
    console.print(f"wrote {', '.join(wrote)}" + (f" and {figure}" if figure else ""))
    if pairs is not None:
        render_paired(console, pairs)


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
    from ..results.diff import diff_runs
    from ..results.store import ResultsError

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
    from ..rerun import rerun
    from ..results.trace import IterationsNotStored, Trace, load_trace

    try:
        return load_trace(run, trial_id)
    except IterationsNotStored as e:
        with console.status(f"{e}; rerunning trial {trial_id} (a worker starts: some seconds)"):
            out = rerun(run, [trial_id])[0]
        console.print(f"{run}: trial {trial_id} rerun: its trial row equals the stored one")
        from ..results.store import one_run_file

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
    from ..results.store import ResultsError
    from ..results.trace import draw_trace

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
@click.option("--stills", type=click.IntRange(min=0, max=12), default=0, show_default=True,
              help="Also write <out>_stills.png: this many frames evenly spaced, side by side (the scene at a few iterations).")
def replay(run, trial_id, out, size, every, stills) -> None:
    """Reruns one trial of a run headless and renders it as a GIF: the scene, the predicted pose,
    the planned path and the meta-parameters of each iteration.

    E.g. dgbench replay results/cluttered_household/grid_search.parquet --trial 3 --out episode.gif
    """
    from ..results.store import ResultsError
    from ..video import ReplayOptions
    from ..video import replay as replay_trial

    try:
        options = ReplayOptions(size[0], size[1], every, stills=stills)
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
    if stills:
        from ..video import stills_path

        console.print(f"wrote {stills_path(result.path)} ({stills} frames side by side)")
