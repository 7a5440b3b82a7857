"""Committed results are reproduced: a fresh run of the same trials gives the same rows.

The rows under ``results/`` were computed by an earlier commit of the same benchmark version
and the same numerics (library versions and code paths, dgbench/numerics.py);
any change since (a faster collision check, a reused world) must leave every trial row and
every iteration row identical under the virtual clock. The fast subset reruns a few short
trials; ``-m slow`` reruns all committed trials of the reference run.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from dgbench.numerics import fingerprint, pinnable
from dgbench.pipeline.clock import COST_MODEL
from dgbench.plugins import prepare_agent
from dgbench.results.diff import same_value  # what `dgbench diff` compares
from dgbench.results.store import read_iterations, read_run_meta, read_trials
from dgbench.runner import LocalPool, RunSpec, benchmark_version
from dgbench.scenario.suites import load_setup

RESULTS = Path(__file__).resolve().parents[1] / "results"
REFERENCE = RESULTS / "blocks_3_6" / "fixed_look_ahead=2_time_budget=1.parquet"
RERUN = ("dgbench run --agent fixed --param look_ahead=2 --param time_budget=1 --setup blocks_3_6 --trials 500")


def _reference():
    # The reference is part of the repository: missing or stale, it is a failure, not a skip
    # (a benchmark change that forgot to rerun it would otherwise pass unnoticed).
    assert REFERENCE.exists(), f"{REFERENCE} is missing: run `{RERUN}` and commit it"
    meta = read_run_meta(REFERENCE)
    current = benchmark_version(load_setup("blocks_3_6").checksum, COST_MODEL.version)
    assert meta is not None and meta.benchmark_version == current, (
        f"{REFERENCE.name} is of benchmark version {meta.benchmark_version if meta else '?'}, this code is {current}: "
        f"move it to results/archive/, run `{RERUN}` and commit it")
    # Rows agree to the last bit only between equal numerics (numerics.py): a machine that cannot
    # take the pinned paths cannot reproduce them; one that can and differs is a failure.
    if not pinnable():
        pytest.skip(f"this machine cannot pin the numerics of {REFERENCE.name} ({meta.numerics})")
    assert meta.numerics == fingerprint(), f"{REFERENCE.name} was made with numerics {meta.numerics!r}, this process has {fingerprint()!r}"
    return meta


def _compare(trial_ids: list[int]) -> None:
    meta = _reference()
    agent = prepare_agent("fixed", {"look_ahead": 2, "time_budget": 1})
    spec = RunSpec(meta.setup, agent, benchmark_version=meta.benchmark_version)
    want_trials = {r["trial_id"]: r for r in read_trials(REFERENCE).to_pylist()}
    want_iters: dict[int, list[dict]] = {}
    for r in read_iterations(REFERENCE).to_pylist():
        want_iters.setdefault(r["trial_id"], []).append(r)
    for out in LocalPool(1).run(spec, trial_ids):
        got, want = out.row.to_dict(), want_trials[out.trial_id]
        differ = {k: (got[k], want[k]) for k in want if not same_value(got[k], want[k])}
        assert not differ, f"trial {out.trial_id}: {differ}"
        if out.trial_id not in want_iters and meta.iterations != "full":
            continue  # the run did not store this trial's iterations (--iterations sample)
        rows = [r.to_dict() for r in out.iterations]
        wanted = sorted(want_iters.get(out.trial_id, []), key=lambda r: r["iteration"])
        assert len(rows) == len(wanted), f"trial {out.trial_id}: {len(rows)} iterations, {len(wanted)} stored"
        for g, w in zip(rows, wanted):
            differ = {k: (g[k], w[k]) for k in w if not same_value(g[k], w[k])}
            assert not differ, f"trial {out.trial_id} iteration {w['iteration']}: {differ}"


def _shortest(n: int = 3) -> list[int]:
    """The reference run's n shortest episodes (by simulated time) among those whose iteration
    rows it stored, chosen from its rows."""
    stored = set(read_iterations(REFERENCE).column("trial_id").to_pylist())
    rows = sorted((r for r in read_trials(REFERENCE).to_pylist() if r["trial_id"] in stored),
                  key=lambda r: (r["episode_time"], r["trial_id"]))
    return [r["trial_id"] for r in rows[:n]]


def test_short_trials_reproduce_the_committed_rows():
    _reference()
    _compare(_shortest())


@pytest.mark.slow
def test_every_committed_trial_reproduces():
    _compare(sorted(read_trials(REFERENCE).column("trial_id").to_pylist()))


@pytest.mark.slow
@pytest.mark.parametrize("setup", ["blocks_7_9", "household", "cluttered_household"])
def test_the_other_setups_committed_rows_reproduce(setup):
    """Every fourth of the first 50 trials of each other leaderboard run (those whose iteration
    rows are stored), trial and iteration rows, through `dgbench.rerun` (as trace and replay use it)."""
    from dgbench.rerun import rerun

    _reference()  # the same numerics rule
    path = RESULTS / setup / REFERENCE.name
    outs = rerun(path, list(range(0, 50, 4)))  # raises naming the column if a trial row differs
    stored = read_iterations(path).to_pylist()
    for out in outs:
        want = [r for r in stored if r["trial_id"] == out.trial_id]
        assert [r.to_dict() for r in out.iterations] == want, f"{setup} trial {out.trial_id}: iteration rows differ"
