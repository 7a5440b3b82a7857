"""Running stored trials again from their run's record: the same rows, on demand.

Under the virtual clock a trial's rows depend on its seed alone, so a run need not keep every
trial's iteration rows (``dgbench run --iterations sample|none``): ``dgbench trace`` and
``dgbench replay`` run the trial again here, through the runner's own worker and fork, and
refuse to show a rerun whose trial row differs from the stored one.
"""

from __future__ import annotations

import shlex
from pathlib import Path

from .results.store import TRIAL_SCHEMA, ResultsError, RunMeta, one_run_file, read_run_meta, read_table
from .runner import LocalPool, RunSpec, TrialOutput, benchmark_version

# Columns a rerun must reproduce exactly (all of them: the clock is virtual).
COMPARED = tuple(f.name for f in TRIAL_SCHEMA)


def _cost_of(meta: RunMeta) -> str:
    from .pipeline.clock import PROFILES

    if meta.cost:
        return meta.cost
    for name, model in PROFILES.items():  # runs made before the profile's name was recorded
        if f".cost-{model.version}." in meta.benchmark_version:
            return name
    raise ResultsError(f"run of {meta.agent} on {meta.setup}: its benchmark version {meta.benchmark_version} names "
                       "no cost profile of this dgbench")


def _agent_of(meta: RunMeta) -> tuple[str, dict]:
    from .plugins import parse_param_args

    words = shlex.split(meta.agent_spec)
    if not words:
        raise ResultsError(f"run of {meta.agent} on {meta.setup}: its record names no agent")
    if meta.agent_params:
        return words[0], dict(meta.agent_params)
    return words[0], parse_param_args(w for w in words[1:] if w != "--param")


def spec_of(run: str | Path) -> RunSpec:
    """The RunSpec that made the run file `run`, checked to be reproducible by this dgbench."""
    from .scenario.suites import load_setup

    path = one_run_file(run)
    meta = read_run_meta(path)
    if meta is None:
        raise ResultsError(f"{path}: no run record beside it (.run.json): cannot tell how it was made")
    if meta.clock != "virtual":
        raise ResultsError(f"{path}: a {meta.clock}-clock run depends on the machine's timing; its trials cannot be rerun "
                           "to the same rows")
    cost = _cost_of(meta)
    from .pipeline.clock import profile

    here = benchmark_version(load_setup(meta.setup).checksum, profile(cost).version)
    if here != meta.benchmark_version:
        raise ResultsError(f"{path}: benchmark version {meta.benchmark_version}, this dgbench runs {here}: a rerun "
                           "would not reproduce its rows (check out the dgbench that made it)")
    from .plugins import AgentError, prepare_agent

    name, params = _agent_of(meta)
    try:
        agent = prepare_agent(name, params, check=False)
    except (AgentError, ValueError) as e:
        raise ResultsError(f"{path}: cannot rebuild its agent: {e}") from e
    if agent.label != meta.agent:
        raise ResultsError(f"{path}: its agent {name} with {params} is labelled {agent.label} here, the run says {meta.agent}")
    return RunSpec(meta.setup, agent, meta.clock, None, cost=cost, iterations="full",
                   benchmark_version=meta.benchmark_version, numerics=meta.numerics)


def rerun(run: str | Path, trial_ids: list[int], workers: int = 1) -> list[TrialOutput]:
    """Trials `trial_ids` of `run` run again, in a worker of their own; each checked against the
    stored trial row (ResultsError naming the columns that differ)."""
    path = one_run_file(run)
    spec = spec_of(path)
    stored = {r["trial_id"]: r for r in read_table(path, TRIAL_SCHEMA).to_pylist() if r["trial_id"] in set(trial_ids)}
    missing = sorted(set(trial_ids) - set(stored))
    if missing:
        raise ResultsError(f"{path}: has no trial {', '.join(map(str, missing))}")
    try:
        outs = sorted(LocalPool(workers).run(spec, list(trial_ids)), key=lambda o: o.trial_id)
    except RuntimeError as e:  # WorkerStartError: this process's numerics, a missing agent
        raise ResultsError(f"{path}: cannot rerun: {e}") from e
    for out in outs:
        check_same(path, stored[out.trial_id], out.row.to_dict())
    return outs


def check_same(path: Path, stored: dict, again: dict) -> None:
    """ResultsError unless the rerun's trial row equals the stored one in every column."""
    differ = [c for c in COMPARED if stored.get(c) != again.get(c)]
    if differ:
        shown = "; ".join(f"{c}: stored {stored.get(c)!r}, rerun {again.get(c)!r}" for c in differ[:3])
        raise ResultsError(f"{path}: trial {stored['trial_id']} rerun differs from the stored row ({shown}): "
                           "the code or the numerics changed since the run; its iterations cannot be regenerated here")
