"""Running agents: list-agents, run, calibrate."""

from __future__ import annotations

import os
import time
from collections import Counter
from contextlib import ExitStack
from pathlib import Path

import click
from rich.table import Table

from ..isolation.host import Limits
from ..pipeline.clock import DEFAULT_PROFILE, PROFILES
from ..scenario.format import ScenarioError
from ..scenario.setups import SETUPS
from .app import _fail, console, err_console, main
from .progress import progress_bar


@main.command()
@click.option("--setup", type=click.Choice(list(SETUPS)), default="blocks_3_6", show_default=True)
@click.option("--reference", is_flag=True,
              help="Time the reference implementations (the paper's kind) beside the paper and fast profiles.")
def calibrate(setup, reference) -> None:
    """Measures the virtual clock's operations on this machine, beside the frozen charges."""
    if reference:
        _calibrate_reference(setup)
        return
    from ..calibration.fast_profile import calibrate as measure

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
    from ..calibration.reference import reference_calibration
    from ..learning.actor import Actor
    from ..pipeline.clock import PROFILES

    paper, fast = PROFILES["paper"], PROFILES["fast"]
    with console.status(f"timing the reference implementations on {setup}'s first 5 trials (about a minute)"):
        rows = reference_calibration(lambda: Actor(2), setup)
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
                  "(dgbench/calibration/reference.py)[/]")


@main.command("list-agents")
def list_agents_cmd() -> None:
    """Every registered agent (built-ins and installed plugins), with where it comes from."""
    from rich.markup import escape

    from ..api import AgentError
    from ..isolation.host import list_isolated
    from ..isolation.wire import WireError

    try:
        rows = list_isolated()  # the agents load in a confined process, not here (docs/sandbox.md)
    except (AgentError, WireError) as e:
        _fail(f"listing the agents failed: {e}")
    table = Table(title="dgbench agents (entry-point group dgbench.agents; or --agent path/to/file.py:Class)")
    for col in ("agent", "parameters", "reads by default", "from"):
        table.add_column(col)
    for a in rows:
        if a["error"]:
            table.add_row(escape(a["name"]), "", "", f"[red]cannot load: {escape(a['error'])}[/]")
        else:
            table.add_row(escape(a["name"]), escape(", ".join(a["parameters"]) or "-"), escape(a["reads"]), escape(a["origin"]))
    console.print(table)


def _unwritable(out: Path) -> str | None:
    """Why results cannot be written under `out`, or None: checked before any trial runs."""
    import tempfile

    if out.exists() and not out.is_dir():
        return f"--out {out}: not a folder"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"--out {out}: cannot create it ({e.strerror or e})"
    try:
        with tempfile.NamedTemporaryFile(dir=out, prefix=".dgbench-write-test-"):
            pass
    except OSError as e:
        return f"--out {out}: cannot write there ({e.strerror or e})"
    return None


def _warn_numerics() -> None:
    from ..numerics import check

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
@click.option("--trial-timeout", type=click.FloatRange(min=1), default=1800.0, show_default=True,
              help="Wall-clock seconds a trial may take before its episode is killed and stored as an error "
                   "(an agent that hangs); never part of the rows otherwise.")
@click.option("--agent-process", type=click.Choice(["sandbox", "none"]), default="sandbox", show_default=True,
              help="sandbox: the agent runs in a confined process of its own (memory, CPU, writes and signals limited; "
                   "see docs/sandbox.md); none: in the episode's process (debugging; no limits). Rows are the same.")
@click.option("--allow-unconfined", "allow_unconfined", default=None, metavar="MECHANISMS",
              help="Run sandboxed even where these of the sandbox's mechanisms cannot be applied (comma-separated names, "
                   "as the refusal lists them, or 'all'); without it such a run is refused. The run is recorded as not "
                   "fully confined (run.json, scores, LEADERBOARD.md).")
@click.option("--decision-timeout", type=click.FloatRange(min=0.1), default=Limits.decision_timeout, show_default=True,
              help="Wall-clock seconds a sandboxed agent may take to answer reset() or act() before its trial ends in an error.")
@click.option("--agent-memory", type=click.FloatRange(min=0.25), default=Limits.memory_gib, show_default=True,
              help="GiB of memory for a sandboxed agent's whole process tree (its cgroup; also each process's address space).")
@click.option("--agent-allowance", type=click.FloatRange(min=0.001), default=Limits.allowance_per_decision, show_default=True,
              help="Seconds per decision (CPU, or wall time to answer) a sandboxed agent may use on average over an "
                   f"episode, plus {Limits.allowance_start:g} s, past which its trial ends in an error: the virtual clock "
                   "charges a decision a constant, so an agent's own computation is limited instead.")
@click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="Where trials run: worker processes on this machine, or Ray actors on a cluster (same rows; "
                   "pip install 'dgbench[ray]').")
@click.option("--address", default=None, help="The Ray cluster to join (ray start --head prints it; default: a new "
              "local Ray instance). Only with --executor ray.")
def run(agent_spec, setup, trials, workers, clock, cost, params, out_dir, scenarios, iterations, trial_timeout,
        agent_process, allow_unconfined, decision_timeout, agent_memory, agent_allowance, executor, address) -> None:
    """Runs an agent on a setup's frozen trials; resumes where a previous run stopped."""
    from ..confinement import parse_allowed
    from ..plugins import parse_param_args
    from ..runner import RunLockedError, run_lock

    try:
        allowed = parse_allowed(allow_unconfined)
        raw = parse_param_args(params)
    except ValueError as e:
        _fail(str(e))
    if address and executor != "ray":
        _fail("--address names a Ray cluster: add --executor ray")
    problem = _unwritable(out_dir)
    if problem:
        _fail(problem)
    with ExitStack() as stack:
        try:  # before any of the agent's code runs, its preparation included
            held = stack.enter_context(run_lock(out_dir, setup, agent_spec, raw))
        except RunLockedError as e:
            _fail(str(e))
        _run_held(held, allowed, raw, agent_spec, setup, trials, workers, clock, cost, out_dir, scenarios, iterations,
                  trial_timeout, agent_process, decision_timeout, agent_memory, agent_allowance, executor, address)


def _run_held(held, allowed, raw, agent_spec, setup, trials, workers, clock, cost, out_dir, scenarios, iterations,
              trial_timeout, agent_process, decision_timeout, agent_memory, agent_allowance, executor, address) -> None:
    """`run`, its lock held."""
    from rich.markup import escape

    from ..api import AgentError
    from ..isolation.host import prepare
    from ..isolation.wire import WireError
    from ..plugins import prepare_agent
    from ..results.store import ResultsError
    from ..runner import LocalPool, RunSpec
    from ..runner import run as run_trials
    from ..scenario.suites import load_setup, scenarios_dir

    limits = Limits(decision_timeout=decision_timeout, memory_gib=agent_memory, allowance_per_decision=agent_allowance,
                    never_shown=tuple(str(d) for d in {Path(scenarios or scenarios_dir()), Path(out_dir)}))
    try:
        if agent_process == "sandbox":  # not even this process runs the agent's code
            spec = prepare(agent_spec, raw, limits)
        else:
            spec = prepare_agent(agent_spec, raw)
    except (AgentError, ValueError, WireError) as e:
        _fail(str(e))
    try:
        suite = load_setup(setup, scenarios)
    except ScenarioError as e:
        _fail(str(e))
    n = min(trials or len(suite.trials), len(suite.trials))
    if trials and trials > n:
        err_console.print(f"[yellow]note:[/] {setup} has {n:,} trials: running all {n:,}, not {trials:,}")
    if executor == "ray":
        from ..ray_executor import RayPool, RayUnavailable

        pool = RayPool(workers, address)
        try:
            pool.connect()
            workers = workers or pool.cluster_cpus()
        except RayUnavailable as e:
            _fail(str(e))
        dashboard = pool.dashboard_url and (pool.dashboard_url if "://" in pool.dashboard_url else f"http://{pool.dashboard_url}")
        where = f"Ray cluster {address or '(local instance)'}" + (f", dashboard {dashboard}" if dashboard else "")
        console.print(f"[bold]{where}[/]: {pool.cluster_cpus()} CPUs")
    else:
        workers = workers or os.cpu_count() or 1
        pool = LocalPool(workers)
    rs = RunSpec(setup, spec, clock, str(scenarios) if scenarios else None, cost=cost, iterations=iterations,
                 trial_timeout=trial_timeout, agent_process=agent_process, limits=limits)
    console.print(f"[bold]{spec.label}[/] on [bold]{setup}[/]: {n} trials, {workers} workers, {clock} clock, "
                  f"{cost} cost profile, iterations {iterations}, agent process {agent_process} ({spec.origin})")
    _warn_numerics()
    t0 = time.perf_counter()
    with progress_bar() as bar:
        task = bar.add_task(setup, total=n, info="")

        def on_result(out, prog):
            ran = prog.done - prog.resumed
            per_s = ran / max(time.perf_counter() - t0, 1e-9)  # all workers together (the whole cluster under Ray)
            bar.update(task, completed=prog.done, info=f"success {prog.successes}/{ran} ({prog.successes / max(ran, 1):.1%}), "
                                                        f"errors {prog.errors}, {per_s:.2f} episodes/s")

        try:
            store = run_trials(rs, n, str(out_dir), pool, on_result, allow_unconfined=allowed, held=held,
                               on_sandbox=lambda sandbox: console.print(escape(sandbox.line())))
        except KeyboardInterrupt:
            _fail("interrupted: finished trials are saved; run the same command to carry on", 130)
        except OSError as e:  # a full disk, a folder gone or made read-only mid-run
            _fail(f"writing results under {out_dir} failed ({e.strerror or e}); the trials stored before it are kept: "
                  "free the space or fix the folder and run the same command to carry on")
        except RuntimeError as e:  # WorkerStartError, UnconfinedError, or results of another benchmark version
            _fail(str(e))
        except ResultsError as e:  # a stored file that cannot be read (a corrupted part, a damaged table)
            _fail(f"{str(e).rstrip('.')}. Move that file away and run the same command: the trials it held run again, nothing else is lost")
    from ..results.store import read_trials

    table = read_trials(store.trials_path)
    ok = sum(table.column("success").to_pylist())
    outcomes = Counter(table.column("outcome").to_pylist())
    console.print(f"{table.num_rows} trials stored in {store.trials_path} ({time.perf_counter() - t0:.0f} s this run): "
                  f"success {ok}/{table.num_rows} ({ok / max(table.num_rows, 1):.1%}); " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))
    errors = [e for e in table.column("error").to_pylist() if e]
    if errors:
        err_console.print(f"[yellow]{len(errors)} trials ended in an error; the first:[/] {errors[0].splitlines()[0]}")
