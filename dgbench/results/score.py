"""Scoring: success rates with intervals, paired comparisons, rich tables (LEADERBOARD.md: `leaderboard`).

Reads only the result files (pyarrow, numpy, scipy): scoring never needs the simulator.

Statistics, and why:

- Success rate: successes over all trials of the run, errors included (a crashing agent
  fails its trial), with a 95 % Wilson score interval, which keeps its coverage at 0 %, 100 %
  and small n where the Wald interval collapses.
- Grasping time: mean and sample standard deviation (ddof = 1) over *successful trials only*,
  as in the paper (a failed trial has no grasp time); null with fewer than one (two) successes.
- Paired comparison of two agents on the trials both ran: the difference in success rate with
  Newcombe's (1998) hybrid score interval for paired proportions (his method 10: the Wilson
  intervals of both rates combined with the continuity-corrected correlation phi), which,
  unlike the Wald interval on the discordant pairs, stays inside [-1, 1] and behaves at small
  counts; and McNemar's exact test, a two-sided binomial test of b against b + c at 1/2 (b: the
  common trials only the agent succeeded on, c: only the reference; tables name them so).

Scores never mix benchmark versions: within one setup every run must carry the same version
(or, when asked, the minority versions are excluded and listed in the table's metadata).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from scipy import stats

from ..scenario.setups import MAIN_SETUPS
from .store import (
    OUTCOMES,
    PARTS_SUFFIX,
    TRIALS_SUFFIX,
    ResultsError,
    ResultStore,
    RunMeta,
    is_run,
    read_run_meta,
    read_table,
    trial_files,
    write_parquet,
)

Z95 = float(stats.norm.ppf(0.975))
PAPER_SETUPS = MAIN_SETUPS  # the paper's four, in its table's order
PAPER_AGENTS = ("random", "grid_search", "bo", "online_ik", "online_reachability", "mc_t", "mc_l", "mc_tl")
SETUP_TITLES = MappingProxyType({
    "blocks_3_6": "3-6 Random Blocks",
    "blocks_7_9": "7-9 Random Blocks",
    "household": "Household",
    "cluttered_household": "Cluttered Household",
})
PAPER_NAMES = MappingProxyType({
    "random": "Random", "grid_search": "Grid-search", "bo": "BO", "online_ik": "Online-IK",
    "online_reachability": "Online-reachability", "mc_t": "MC (T)", "mc_l": "MC (L)", "mc_tl": "MC (T + L)",
})
SCORES_FILE = "scores.parquet"
EXCLUDED_KEY = b"dgbench.excluded"


class VersionMismatchError(ResultsError):
    """Runs (or rows of one file) with different benchmark versions; `files` names them."""

    def __init__(self, message: str, files: list[Path]):
        super().__init__(message)
        self.files = files


# ---------------------------------------------------------------- statistics


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials; (nan, nan) when n == 0."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def newcombe_paired_interval(a: int, b: int, c: int, d: int, z: float = Z95) -> tuple[float, float]:
    """Newcombe's method-10 interval for p1 - p2 from a paired 2x2 table.

    a: both succeed, b: only the first, c: only the second, d: neither; p1 = (a+b)/n, p2 = (a+c)/n.
    """
    n = a + b + c + d
    if n == 0:
        return math.nan, math.nan
    p1, p2 = (a + b) / n, (a + c) / n
    l1, u1 = wilson_interval(a + b, n, z)
    l2, u2 = wilson_interval(a + c, n, z)
    margins = (a + b) * (c + d) * (a + c) * (b + d)
    phi = 0.0
    if margins > 0:
        cross = a * d - b * c
        if cross > n / 2:
            cross -= n / 2
        elif cross >= 0:
            cross = 0.0
        phi = cross / math.sqrt(margins)
    diff = p1 - p2
    lo = diff - math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    hi = diff + math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    return max(-1.0, lo), min(1.0, hi)


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value: binomial test of b successes in b + c at 1/2."""
    if b + c == 0:
        return 1.0
    return float(stats.binomtest(b, b + c, 0.5, alternative="two-sided").pvalue)


# ---------------------------------------------------------------- loading runs


@dataclass(frozen=True)
class Run:
    """One (setup, agent) trial file, validated, with its metadata if any."""

    path: Path
    setup: str
    agent: str
    benchmark_version: str | None
    clock: str | None
    trials: pa.Table
    meta: RunMeta | None


def _only(table: pa.Table, column: str, path: Path, what: str) -> str | None:
    values = sorted(set(table.column(column).to_pylist()))
    if len(values) > 1:
        if column == "benchmark_version":
            raise VersionMismatchError(f"{path}: one file mixes {what}: {', '.join(values)}", [path])
        raise ResultsError(f"{path}: one file holds several {what}: {', '.join(values)}")
    return values[0] if values else None


def load_run(path: Path) -> Run:
    """The run whose trial file is (or, while its trials are still in parts, will be) `path`:
    parts count as stored trials, as they do for the runner's resume."""
    parts = path.with_name(path.name[: -len(TRIALS_SUFFIX)] + PARTS_SUFFIX)
    if parts.is_dir():
        table = ResultStore(path.parent.parent, path.parent.name, path.name[: -len(TRIALS_SUFFIX)]).read_trials()
    else:
        table = read_table(path)
    meta = read_run_meta(path)
    setup = _only(table, "setup", path, "setups") or (meta.setup if meta else path.parent.name)
    agent = _only(table, "agent", path, "agents") or (meta.agent if meta else path.name[: -len(".parquet")])
    version = _only(table, "benchmark_version", path, "benchmark versions")
    clock = _only(table, "clock", path, "clocks")
    if meta is not None:
        if version is not None and meta.benchmark_version != version:
            raise VersionMismatchError(
                f"{path}: rows have benchmark version {version} but its run.json says {meta.benchmark_version}", [path])
        version = version or meta.benchmark_version
        clock = clock or meta.clock
    ids = table.column("trial_id").to_numpy()
    if len(np.unique(ids)) != len(ids):
        raise ResultsError(f"{path}: duplicate trial ids (was the run consolidated?)")
    _check_rows(table, path, setup)
    return Run(path, setup, agent, version, clock, table, meta)


def _frozen_header(setup: str) -> dict | None:
    """The header of the frozen public suite of `setup`, None when it is not one of dgbench's."""
    from ..scenario.setups import SETUPS
    from ..scenario.suites import read_header, setup_path

    if setup not in SETUPS or not setup_path(setup).exists():
        return None
    return read_header(setup)


def _frozen_checksum(setup: str) -> str | None:
    """The first 12 hex digits of the frozen public suite's checksum, None for an unknown setup."""
    head = _frozen_header(setup)
    return None if head is None else str(head["checksum"])[:12]


def _suite_text(setup: str, versions: list[str]) -> str:
    """Which suite a setup's scores come from: the frozen public one, or another (a private seed)."""
    found = sorted({v.split(".")[0].removeprefix("suite-") for v in versions if v.startswith("suite-")})
    if not found:
        return ""
    frozen = _frozen_checksum(setup)
    which = "the frozen public suite" if found == [frozen] else "another suite than the public one (a private seed?)"
    return f"`{setup}` {which} (`{', '.join(found)}`)"


def _suite_size(setup: str) -> int | None:
    """Trials in the frozen suite of `setup`, None when it is not one of dgbench's."""
    head = _frozen_header(setup)
    return None if head is None else int(head["generator"]["n_trials"])


def _check_rows(table: pa.Table, path: Path, setup: str) -> None:
    """Rows a run cannot have produced are refused, naming the trial and the field: a trial id
    outside the suite, a grasping time on a failure, a negative one or one after the episode."""
    rows = table.select(["trial_id", "success", "grasp_time", "episode_time"]).to_pylist()
    n = _suite_size(setup)
    for r in rows:
        tid, gt = r["trial_id"], r["grasp_time"]
        if tid < 0 or (n is not None and tid >= n):
            raise ResultsError(f"{path}: trial {tid} is not a trial of {setup}'s suite (0 to {(n or 1) - 1})")
        if (gt is not None) != bool(r["success"]):
            raise ResultsError(f"{path}: trial {tid}: grasp_time {gt!r} with success {r['success']}")
        if gt is not None and not 0.0 <= gt <= r["episode_time"] + 1e-9:
            raise ResultsError(f"{path}: trial {tid}: grasp_time {gt} outside the episode (0 to {r['episode_time']} s)")


def load_runs(results_dir: str | os.PathLike, exclude_mismatched: bool = False) -> tuple[list[Run], list[Path]]:
    """All runs under a results folder and the files excluded for a minority benchmark version.

    Within one setup every run must have the same benchmark version; otherwise a
    VersionMismatchError names the files, or, with `exclude_mismatched`, the runs whose version
    is not the setup's most common one are dropped (a tie is still an error).
    """
    files = trial_files(results_dir)
    if Path(results_dir).is_dir():  # runs interrupted before their first consolidation: only parts so far
        files += sorted(f for f in (d.with_name(d.name[: -len(PARTS_SUFFIX)] + TRIALS_SUFFIX)
                                    for d in Path(results_dir).glob(f"*/*{PARTS_SUFFIX}") if d.is_dir())
                        if not f.exists() and is_run(f))
    runs = [load_run(p) for p in files]
    seen: dict[tuple[str, str], Path] = {}
    for r in runs:
        key = (r.setup, r.agent)
        if key in seen:
            raise ResultsError(f"{seen[key]} and {r.path} both hold {r.setup}/{r.agent}")
        seen[key] = r.path
    kept, excluded = [], []
    for setup in sorted({r.setup for r in runs}):
        group = [r for r in runs if r.setup == setup]
        by_version: dict[str, list[Run]] = {}
        for r in group:
            if r.benchmark_version is not None:
                by_version.setdefault(r.benchmark_version, []).append(r)
        if len(by_version) > 1:
            listing = "; ".join(f"{v}: {', '.join(str(r.path) for r in rs)}" for v, rs in sorted(by_version.items()))
            files = [r.path for rs in by_version.values() for r in rs]
            counts = sorted((len(rs) for rs in by_version.values()), reverse=True)
            if not exclude_mismatched:
                raise VersionMismatchError(f"setup {setup} mixes benchmark versions ({listing})", files)
            if counts[0] == counts[1]:
                raise VersionMismatchError(
                    f"setup {setup} mixes benchmark versions with no majority to keep ({listing})", files)
            major = max(by_version, key=lambda v: len(by_version[v]))
            odd = [r for r in group if r.benchmark_version not in (None, major)]
            excluded += [r.path for r in odd]
            group = [r for r in group if r not in odd]
        kept += group
    return kept, excluded


# ---------------------------------------------------------------- scores


def _doc(name: str, type_: pa.DataType, doc: str, nullable: bool = True) -> pa.Field:
    return pa.field(name, type_, nullable=nullable, metadata={"doc": doc})


SCORE_SCHEMA = pa.schema(
    [
        _doc("setup", pa.string(), "setup name", False),
        _doc("agent", pa.string(), "agent name", False),
        _doc("n_trials", pa.int64(), "trials in the result file", False),
        _doc("n_expected", pa.int64(), "trials the run was asked for (run.json); null if unknown"),
        _doc("complete", pa.bool_(), "n_trials >= n_expected; false when n_expected is unknown", False),
        _doc("success_rate", pa.float64(), "successes / n_trials (errors count as failures)"),
        _doc("ci_low", pa.float64(), "95% Wilson score interval, lower end"),
        _doc("ci_high", pa.float64(), "95% Wilson score interval, upper end"),
        _doc("grasp_time_mean", pa.float64(), "mean grasping time (s) over successful trials only"),
        _doc("grasp_time_std", pa.float64(), "sample std (ddof=1) of grasping time (s) over successful trials only"),
    ]
    + [_doc(f"n_{o}", pa.int64(), f"trials with outcome {o}", False) for o in OUTCOMES]
    + [
        _doc("benchmark_version", pa.string(), "benchmark version of every trial in the run"),
        _doc("clock", pa.string(), "virtual | wall"),
        _doc("trials_file", pa.string(), "the result file scored", False),
        _doc("confined", pa.bool_(), "whether every trial's agent ran with every required sandbox mechanism "
             "(dgbench.confinement.REQUIRED; run.json); null: not recorded (runs made before dgbench recorded it)"),
        _doc("confinement_skipped", pa.string(), "the sandbox mechanisms the run went without, comma-separated "
             "('sandbox': the agent ran in-process); null: not recorded"),
    ]
)


def _order(setup: str, agent: str) -> tuple:
    s = PAPER_SETUPS.index(setup) if setup in PAPER_SETUPS else len(PAPER_SETUPS)
    a = PAPER_AGENTS.index(agent) if agent in PAPER_AGENTS else len(PAPER_AGENTS)
    return (s, setup, a, agent)


def score_run(run: Run) -> dict:
    """The SCORE_SCHEMA row of one run."""
    t = run.trials
    n = t.num_rows
    outcomes = t.column("outcome").to_pylist()
    counts = {o: outcomes.count(o) for o in OUTCOMES}
    k = counts["success"]
    lo, hi = wilson_interval(k, n)
    gt = pc.filter(t.column("grasp_time"), t.column("success")).to_numpy(zero_copy_only=False).astype(float)
    n_expected = run.meta.n_trials if run.meta else None
    return {
        "setup": run.setup,
        "agent": run.agent,
        "n_trials": n,
        "n_expected": n_expected,
        "complete": n_expected is not None and n >= n_expected,
        "success_rate": k / n if n else None,
        "ci_low": lo if n else None,
        "ci_high": hi if n else None,
        "grasp_time_mean": float(gt.mean()) if len(gt) else None,
        "grasp_time_std": float(gt.std(ddof=1)) if len(gt) > 1 else None,
        **{f"n_{o}": counts[o] for o in OUTCOMES},
        "benchmark_version": run.benchmark_version,
        "clock": run.clock,
        "trials_file": str(run.path),
        "confined": run.meta.confined if run.meta else None,
        "confinement_skipped": ", ".join(run.meta.confinement_skipped)
        if run.meta and run.meta.confinement_skipped is not None else None,
    }


def score(results_dir: str | os.PathLike, exclude_mismatched: bool = False, write: bool = True) -> pa.Table:
    """Per (setup, agent) scores of every run under `results_dir`; writes `scores.parquet` there.

    Files excluded for a mismatched version are listed in the table's metadata
    (see `excluded_files`).
    """
    runs, excluded = load_runs(results_dir, exclude_mismatched)
    rows = sorted((score_run(r) for r in runs), key=lambda row: _order(row["setup"], row["agent"]))
    table = pa.Table.from_pylist(rows, schema=SCORE_SCHEMA)
    table = table.replace_schema_metadata({EXCLUDED_KEY: json.dumps([str(p) for p in excluded]).encode()})
    if write:
        write_parquet(table, Path(results_dir) / SCORES_FILE)
    return table


def excluded_files(scores: pa.Table) -> list[str]:
    """Files `score` left out for a mismatched benchmark version."""
    raw = (scores.schema.metadata or {}).get(EXCLUDED_KEY)
    return json.loads(raw) if raw else []


# ---------------------------------------------------------------- paired comparisons


PAIRED_SCHEMA = pa.schema([
    _doc("setup", pa.string(), "setup name", False),
    _doc("agent", pa.string(), "the agent compared", False),
    _doc("against", pa.string(), "the reference agent", False),
    _doc("n_common", pa.int64(), "trials both agents ran (inner join on trial_id)", False),
    _doc("success_rate", pa.float64(), "the agent's success rate on the common trials"),
    _doc("success_rate_against", pa.float64(), "the reference's success rate on the common trials"),
    _doc("difference", pa.float64(), "success_rate - success_rate_against"),
    _doc("ci_low", pa.float64(), "95% Newcombe (method 10) paired interval, lower end"),
    _doc("ci_high", pa.float64(), "95% Newcombe (method 10) paired interval, upper end"),
    _doc("b", pa.int64(), "common trials only the agent succeeded on", False),
    _doc("c", pa.int64(), "common trials only the reference succeeded on", False),
    _doc("mcnemar_p", pa.float64(), "two-sided exact McNemar p-value (binomial on b of b + c)", False),
])


def _bools(trials: pa.Table) -> np.ndarray:
    return np.asarray(trials.column("success").to_pylist(), dtype=bool)


def paired_row(other: Run, ref: Run) -> dict:
    """Compare `other` with `ref` on the trials both ran."""
    ids_o = other.trials.column("trial_id").to_numpy()
    ids_r = ref.trials.column("trial_id").to_numpy()
    _, io, ir = np.intersect1d(ids_o, ids_r, assume_unique=True, return_indices=True)
    so = _bools(other.trials)[io]
    sr = _bools(ref.trials)[ir]
    n = len(io)
    a, b = int(np.sum(so & sr)), int(np.sum(so & ~sr))
    c, d = int(np.sum(~so & sr)), int(np.sum(~so & ~sr))
    lo, hi = newcombe_paired_interval(a, b, c, d)
    return {
        "setup": other.setup, "agent": other.agent, "against": ref.agent, "n_common": n,
        "success_rate": (a + b) / n if n else None,
        "success_rate_against": (a + c) / n if n else None,
        "difference": (b - c) / n if n else None,
        "ci_low": lo if n else None, "ci_high": hi if n else None,
        "b": b, "c": c, "mcnemar_p": mcnemar_exact(b, c),
    }


def paired(results_dir: str | os.PathLike, against: str, exclude_mismatched: bool = False) -> pa.Table:
    """Every other agent against `against`, per setup where both have results."""
    runs, _ = load_runs(results_dir, exclude_mismatched)
    refs = {r.setup: r for r in runs if r.agent == against}
    if not refs:
        raise ResultsError(f"no results for agent {against!r} under {results_dir}")
    rows = [paired_row(r, refs[r.setup]) for r in runs if r.agent != against and r.setup in refs]
    rows.sort(key=lambda row: _order(row["setup"], row["agent"]))
    return pa.Table.from_pylist(rows, schema=PAIRED_SCHEMA)


# ---------------------------------------------------------------- rich tables


def _agents_in_order(agents) -> list[str]:
    return sorted(set(agents), key=lambda a: (_order("", a)[2], a))


def _setups_in_order(setups) -> list[str]:
    return list(PAPER_SETUPS) + sorted(set(setups) - set(PAPER_SETUPS))


def _rate(x: float | None, lo: float | None, hi: float | None) -> str:
    return "—" if x is None else f"{x:.3f} [{lo:.3f}, {hi:.3f}]"


def _time(mean: float | None, std: float | None) -> str:
    if mean is None:
        return "—"
    return f"{mean:.2f} ± {std:.2f}" if std is not None else f"{mean:.2f}"


def render_scores(console, scores: pa.Table) -> None:
    """Scores as a rich table: one row per (setup, agent), incomplete runs flagged."""
    from rich.table import Table

    table = Table(title="dgbench scores")
    for col, justify in (("setup", "left"), ("agent", "left"), ("trials", "right"), ("success [95% CI]", "right"),
                         ("grasp time (s)", "right"), ("coll", "right"), ("knock", "right"), ("eot", "right"),
                         ("tmo", "right"), ("err", "right"), ("confined", "left"), ("clock", "left"), ("version", "left")):
        table.add_column(col, justify=justify)
    for r in scores.to_pylist():
        expected = r["n_expected"] if r["n_expected"] is not None else "?"
        trials = f"{r['n_trials']}/{expected}"
        table.add_row(
            r["setup"], r["agent"],
            trials if r["complete"] else f"[yellow]{trials} incomplete[/]",
            _rate(r["success_rate"], r["ci_low"], r["ci_high"]),
            _time(r["grasp_time_mean"], r["grasp_time_std"]),
            str(r["n_collision"]), str(r["n_knocked_over"]), str(r["n_end_of_trajectory"]),
            str(r["n_timeout"]), f"[red]{r['n_error']}[/]" if r["n_error"] else "0",
            "?" if r["confined"] is None else "yes" if r["confined"] else "[yellow]no[/]",
            r["clock"] or "?", r["benchmark_version"] or "?",
        )
    console.print(table)
    if any(r["confined"] is None for r in scores.to_pylist()):
        console.print("[dim]confined ?: the run did not record its sandbox (made before dgbench recorded it)[/]")
    for p in excluded_files(scores):
        console.print(f"[yellow]excluded (benchmark version differs):[/] {p}")


def render_paired(console, paired_table: pa.Table) -> None:
    """Paired comparisons as a rich table; differences significant at 5 % are coloured."""
    from rich.table import Table

    rows = paired_table.to_pylist()
    against = rows[0]["against"] if rows else "?"
    table = Table(title=f"paired comparison against {against} (common trials)")
    for col in ("setup", "agent", "n", "agent rate", f"{against} rate", "difference [95% CI]", "only agent succeeded",
                f"only {against} succeeded", "McNemar p"):
        table.add_column(col, justify="left" if col in ("setup", "agent") else "right")
    for r in rows:
        if r["n_common"]:
            diff = f"{r['difference']:+.3f} [{r['ci_low']:+.3f}, {r['ci_high']:+.3f}]"
            if r["mcnemar_p"] < 0.05:
                diff = f"[{'green' if r['difference'] > 0 else 'red'}]{diff}[/]"
            rates = (f"{r['success_rate']:.3f}", f"{r['success_rate_against']:.3f}")
        else:
            diff, rates = "—", ("—", "—")
        table.add_row(r["setup"], r["agent"], str(r["n_common"]), *rates, diff,
                      str(r["b"]), str(r["c"]), f"{r['mcnemar_p']:.3g}")
    console.print(table)
