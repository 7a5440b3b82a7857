"""The scenario commands: list-scenarios, make-scenarios, show."""

from __future__ import annotations

import sys
import time
from collections import Counter
from pathlib import Path

import click
from rich.table import Table

from ..scenario.format import ScenarioError
from ..scenario.setups import SEED_FILE, SETUPS, SUITE_SEED
from .app import _fail, console, main
from .progress import progress_bar


@main.command("list-scenarios")
@click.option("--dir", "directory", type=click.Path(path_type=Path), default=None, help="Scenario folder (default: the frozen suites).")
def list_scenarios(directory: Path | None) -> None:
    """The frozen setups: trials, trajectory types, obstacle counts, objects, checksum."""
    from ..scenario.suites import load_setup, scenarios_dir, setup_path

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


class _Seed(click.ParamType):
    """A suite seed: a non-negative integer, `random` (a new hidden suite) or `hidden` (its seed
    read back from the folder's SEED file)."""

    name = "INTEGER|random|hidden"

    def convert(self, value, param, ctx):
        if isinstance(value, int) or value in ("random", "hidden"):
            return value
        if not str(value).isdigit():
            self.fail(f"{value!r} is not a non-negative integer, `random` or `hidden`", param, ctx)
        return int(value)


@main.command("make-scenarios")
@click.option("--setup", "setups", multiple=True, type=click.Choice(list(SETUPS)), help="Setup(s) to build (default: all).")
@click.option(
    "--seed",
    type=_Seed(),
    default=SUITE_SEED,
    show_default=True,
    help=f"Suite seed; another seed makes a new suite. `random`: a hidden suite from a 128-bit seed drawn from the OS, written to DIR/{SEED_FILE} (owner-only) and not in the files; `hidden`: that seed read back (to --check the suite or add setups).",
)
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None, help="Output folder (default: the frozen suites).")
@click.option("--trials", type=click.IntRange(min=1), default=None, help="Trials per setup (default: each setup's 2,000).")
@click.option("--workers", type=click.IntRange(min=1), default=None, help="Worker processes (default: all cores).")
@click.option("--check", is_flag=True, help="Regenerate in memory and compare with the files (their decompressed text); write nothing.")
def make_scenarios(setups, seed, out_dir, trials, workers, check) -> None:
    """Regenerates the frozen suites from their seeds, or writes a new suite elsewhere."""
    from ..scenario.generate import build_suites, new_hidden_seed, read_hidden_seed
    from ..scenario.suites import scenarios_dir
    from ..sim.clearance import RobotClearance

    frozen = scenarios_dir()
    out_dir = out_dir or frozen
    hidden = seed in ("random", "hidden")
    if hidden and out_dir.resolve() == frozen.resolve():
        _fail(f"--seed {seed} makes a hidden suite, which must not replace the frozen public suites in {frozen}; pass --out DIR, a folder the agent cannot reach")
    if not check and (seed != SUITE_SEED or trials is not None) and out_dir.resolve() == frozen.resolve():
        _fail(f"a suite with another seed or trial count would overwrite the frozen suites in {frozen}; pass --out DIR")
    if seed == "random" and check:
        _fail("--seed random draws a new seed, so there is nothing to check; check a hidden suite with --seed hidden --check --out DIR")
    try:
        seed = new_hidden_seed(out_dir) if seed == "random" else read_hidden_seed(out_dir) if seed == "hidden" else seed
    except ScenarioError as e:
        _fail(str(e))
    setups = list(setups) or list(SETUPS)
    totals = {s: trials or SETUPS[s].n_trials for s in setups}
    t0 = time.perf_counter()
    with progress_bar(width=20, info=False) as bar:
        tasks = {s: bar.add_task(s, total=totals[s]) for s in setups}
        outcomes = build_suites(setups, out_dir, RobotClearance, seed, trials, workers, check, lambda s, n: bar.advance(tasks[s], n), hidden)
    table = Table(title=f"{'checked' if check else 'built'} in {time.perf_counter() - t0:.0f} s")
    for col in ("setup", "trials", "checksum", "status", "file"):
        table.add_column(col)
    colour = {"written": "green", "identical": "green", "differs": "red", "missing": "yellow"}
    for o in sorted(outcomes, key=lambda o: setups.index(o.setup)):
        table.add_row(o.setup, str(o.trials), o.checksum[:12], f"[{colour[o.status]}]{o.status}[/]", str(o.path))
    console.print(table)
    if hidden:
        console.print(f"a hidden suite: its seed is in {out_dir / SEED_FILE} (readable by its owner only), not in its files; keep the folder where no agent can read it")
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
    from ..scenario.suites import load_setup
    from ..sim.render import render_trial

    try:
        s = load_setup(setup, directory)
    except ScenarioError as e:
        _fail(str(e))
    if trial_id >= len(s.trials):
        _fail(f"{setup} has {len(s.trials)} trials; --trial must be below that")
    render_trial(s.trials[trial_id], out_png, width=size[0], height=size[1], title=f"{setup} trial {trial_id}")
    console.print(f"wrote [bold]{out_png}[/]")
