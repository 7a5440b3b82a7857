"""The small versioned file a tuning run leaves for its agent: which fixed pair won, and how.

`dgbench tune grid` writes ``dgbench/data/tuned/grid_search.json`` and `dgbench tune bo`
writes ``dgbench/data/tuned/bo.json``; the ``grid_search`` and ``bo`` agents read them (and
``online_ik`` / ``online_reachability`` take their time budget from the grid file). A file
says what was found (setup, pair, objective with its interval), how (the protocol, and how
it compares with the paper's: 8 x 8 values x 2,000 trials per pair; 300 BO iterations x
1,000 trials), under which benchmark and dgbench version, by which command and when.

Layout (``FORMAT`` = ``dgbench.tuned/1``)::

    {"format": "dgbench.tuned/1", "method": "grid_search", "setup": "blocks_3_6",
     "pair": {"look_ahead": 2.0, "time_budget": 1.0},
     "objective": {"name": "success_rate", "value": .., "ci_low": .., "ci_high": .., "n_trials": ..,
                   "grasp_time_mean": .., "grasp_time_std": ..},
     "protocol": {"values": 8, "trials_per_pair": 2000,            # grid_search
                  "iterations": 300, "trials_per_evaluation": 1000, "seed": 0, "initial_design": 20,  # bo
                  "reduced": false, "paper": {...}, "note": ".."},
     "benchmark_version": "suite-….cost-….dgbench-0.2.0", "dgbench_version": "0.2.0", "clock": "virtual",
     "command": "dgbench tune grid …", "date": "2025-01-01T00:00:00Z", "summary": "path/of/the/summary.parquet"}

It is part of the agent API: the agents read their pair with `tuned_pair` (the full
validator, plus the version rule). `dgbench tune` writes the file (`dgbench.tuning.tuned_file`,
from `Tuned.to_dict`, the layout beside its reader). Standard library only, so that agents and
scoring may import it without the simulator.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from .params import LOOK_AHEAD_RANGE, TIME_BUDGET_RANGE

FORMAT = "dgbench.tuned/1"
METHODS = ("grid_search", "bo")
COMMANDS = {"grid_search": "dgbench tune grid --setup blocks_3_6", "bo": "dgbench tune bo --setup blocks_3_6"}


class TunedFileError(ValueError):
    """A tuned file that is missing or cannot be used; the message names the file and the fix."""


@dataclass(frozen=True)
class Protocol:
    """How much tuning was done: per evaluated pair ``trials``; a grid of ``values`` x ``values``
    pairs, or ``iterations`` BO evaluations (``seed``, ``initial_design`` Sobol points)."""

    trials: int
    values: int | None = None  # grid_search
    iterations: int | None = None  # bo
    seed: int | None = None  # bo
    initial_design: int | None = None  # bo
    refine_values: int | None = None  # grid_search's second stage: a finer grid of this many values per axis
    refine_pairs: int | None = None  # ... of which this many pairs were not on the coarse grid

    @property
    def evaluations(self) -> int:
        if self.values is not None:
            return self.values**2 + (self.refine_pairs or 0)
        return int(self.iterations or 0)

    @property
    def total_trials(self) -> int:
        return self.evaluations * self.trials


PAPER_PROTOCOL = {
    "grid_search": Protocol(trials=2000, values=8),  # paper, Sec. Baselines: 64 pairs x 2,000 trials
    "bo": Protocol(trials=1000, iterations=300),  # 300 SMAC3 iterations x 1,000 trials
}


def is_reduced(method: str, protocol: Protocol) -> bool:
    """Fewer trials per pair, or fewer pairs, than the paper's protocol."""
    paper = PAPER_PROTOCOL[method]
    return protocol.trials < paper.trials or protocol.evaluations < paper.evaluations


def protocol_text(method: str, protocol: Protocol) -> str:
    """One line: what was run, beside the paper's protocol."""
    paper = PAPER_PROTOCOL[method]
    if method == "grid_search":
        ran = f"{protocol.values} x {protocol.values} values, {protocol.trials:,} trials per pair"
        if protocol.refine_values:
            ran += (f", then {protocol.refine_values} x {protocol.refine_values} at half the step around the best "
                    f"({protocol.refine_pairs} new pairs)")
        ref = f"{paper.values} x {paper.values} values, {paper.trials:,} trials per pair"
    else:
        ran = f"{protocol.iterations} iterations x {protocol.trials:,} trials"
        ref = f"{paper.iterations} iterations x {paper.trials:,} trials"
    return f"{'reduced protocol' if is_reduced(method, protocol) else 'paper protocol'}: {ran} (paper: {ref})"


@dataclass(frozen=True)
class Objective:
    """The winning pair's score on the tuning trials: success rate (95 % Wilson interval) and
    grasping time over successful trials."""

    value: float
    ci_low: float
    ci_high: float
    n_trials: int
    grasp_time_mean: float | None = None
    grasp_time_std: float | None = None
    name: str = "success_rate"


@dataclass(frozen=True)
class Tuned:
    """One tuned file's content (see the module's layout)."""

    method: str
    setup: str
    look_ahead: float
    time_budget: float
    objective: Objective
    protocol: Protocol
    benchmark_version: str
    dgbench_version: str
    clock: str
    command: str
    date: str = field(default_factory=lambda: datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"))
    summary: str = ""

    @property
    def reduced(self) -> bool:
        return is_reduced(self.method, self.protocol)

    def to_dict(self) -> dict:
        p = self.protocol
        if self.method == "grid_search":
            protocol = {"values": p.values, "trials_per_pair": p.trials}
            if p.refine_values:
                protocol.update(refine_values=p.refine_values, refine_pairs=p.refine_pairs)
            paper = {"values": PAPER_PROTOCOL[self.method].values, "trials_per_pair": PAPER_PROTOCOL[self.method].trials}
        else:
            protocol = {"iterations": p.iterations, "trials_per_evaluation": p.trials, "seed": p.seed,
                        "initial_design": p.initial_design, "surrogate": "random forest (SMAC3 HPO facade)",
                        "acquisition": "expected improvement"}
            paper = {"iterations": PAPER_PROTOCOL[self.method].iterations,
                     "trials_per_evaluation": PAPER_PROTOCOL[self.method].trials}
        protocol.update(reduced=self.reduced, paper=paper, note=protocol_text(self.method, p))
        o = self.objective
        return {
            "format": FORMAT, "method": self.method, "setup": self.setup,
            "pair": {"look_ahead": self.look_ahead, "time_budget": self.time_budget},
            "objective": {"name": o.name, "value": o.value, "ci_low": o.ci_low, "ci_high": o.ci_high,
                          "n_trials": o.n_trials, "grasp_time_mean": o.grasp_time_mean, "grasp_time_std": o.grasp_time_std},
            "protocol": protocol,
            "benchmark_version": self.benchmark_version, "dgbench_version": self.dgbench_version, "clock": self.clock,
            "command": self.command, "date": self.date, "summary": self.summary,
        }


def default_path(method: str) -> Path:
    """Where the agent of `method` looks by default: the package's ``data/tuned/<method>.json``."""
    _method(method, "default_path")
    return Path(__file__).resolve().parent.parent / "data" / "tuned" / f"{method}.json"


def _method(method: str, where: object) -> str:
    if method not in METHODS:
        raise TunedFileError(f"{where}: unknown tuning method {method!r}; expected one of {', '.join(METHODS)}")
    return method


def _get(d: dict, key: str, path: Path, where: str = ""):
    if not isinstance(d, dict) or key not in d:
        raise TunedFileError(f"{path}: malformed tuned file: missing field '{where}{key}'")
    return d[key]


def _number(d: dict, key: str, path: Path, where: str = "", low: float = -math.inf, high: float = math.inf,
            optional: bool = False) -> float | None:
    v = _get(d, key, path, where)
    if v is None and optional:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not low <= v <= high:
        raise TunedFileError(f"{path}: malformed tuned file: '{where}{key}' = {v!r}, expected a number in [{low:g}, {high:g}]")
    return float(v)


def _count(d: dict, key: str, path: Path, where: str = "", optional: bool = False) -> int | None:
    v = _get(d, key, path, where) if not optional else d.get(key)
    if v is None and optional:
        return None
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise TunedFileError(f"{path}: malformed tuned file: '{where}{key}' = {v!r}, expected a non-negative integer")
    return v


def _text(d: dict, key: str, path: Path) -> str:
    v = _get(d, key, path)
    if not isinstance(v, str):
        raise TunedFileError(f"{path}: malformed tuned file: '{key}' = {v!r}, expected text")
    return v


def read(path: str | os.PathLike, method: str | None = None) -> Tuned:
    """The validated content of a tuned file; a TunedFileError names the file, the field and the fix."""
    path = Path(path)
    if not path.exists():
        hint = f"; make it with `{COMMANDS[method]}`" if method in COMMANDS else ""
        raise TunedFileError(f"{path}: no such tuned file{hint}")
    try:
        raw = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise TunedFileError(f"{path}: malformed tuned file: not valid JSON ({e})") from None
    if not isinstance(raw, dict):
        raise TunedFileError(f"{path}: malformed tuned file: the top level must be a JSON object")
    if raw.get("format") != FORMAT:
        raise TunedFileError(f"{path}: malformed tuned file: format {raw.get('format')!r}, this dgbench reads {FORMAT!r}")
    found = _method(_text(raw, "method", path), path)
    if method is not None and found != method:
        raise TunedFileError(f"{path}: holds a {found} result, expected {method}")
    pair, obj, proto = _get(raw, "pair", path), _get(raw, "objective", path), _get(raw, "protocol", path)
    if found == "grid_search":
        protocol = Protocol(trials=_count(proto, "trials_per_pair", path, "protocol."),
                            values=_count(proto, "values", path, "protocol."),
                            refine_values=_count(proto, "refine_values", path, "protocol.", optional=True),
                            refine_pairs=_count(proto, "refine_pairs", path, "protocol.", optional=True))
    else:
        protocol = Protocol(trials=_count(proto, "trials_per_evaluation", path, "protocol."),
                            iterations=_count(proto, "iterations", path, "protocol."),
                            seed=_count(proto, "seed", path, "protocol.", optional=True),
                            initial_design=_count(proto, "initial_design", path, "protocol.", optional=True))
    objective = Objective(
        value=_number(obj, "value", path, "objective.", 0.0, 1.0),
        ci_low=_number(obj, "ci_low", path, "objective.", 0.0, 1.0),
        ci_high=_number(obj, "ci_high", path, "objective.", 0.0, 1.0),
        n_trials=_count(obj, "n_trials", path, "objective."),
        grasp_time_mean=_number(obj, "grasp_time_mean", path, "objective.", 0.0, optional=True),
        grasp_time_std=_number(obj, "grasp_time_std", path, "objective.", 0.0, optional=True),
        name=str(obj.get("name", "success_rate")),
    )
    return Tuned(
        method=found, setup=_text(raw, "setup", path),
        look_ahead=_number(pair, "look_ahead", path, "pair.", 0.0, LOOK_AHEAD_RANGE[1]),
        time_budget=_number(pair, "time_budget", path, "pair.", 0.0, TIME_BUDGET_RANGE[1]),
        objective=objective, protocol=protocol,
        benchmark_version=_text(raw, "benchmark_version", path), dgbench_version=_text(raw, "dgbench_version", path),
        clock=_text(raw, "clock", path), command=_text(raw, "command", path), date=_text(raw, "date", path),
        summary=str(raw.get("summary", "")),
    )


def tuned_pair(method: str, path: str | os.PathLike | None = None, allow_stale: bool = False) -> Tuned:
    """The validated tuned file an agent of `method` runs (default: the package's).

    Refused (TunedFileError, a ValueError the registry reports as the agent's) when missing,
    naming the command that makes it; when malformed; and when tuned under another dgbench
    version unless `allow_stale`: the pair that was best then need not be best now.
    """
    from .. import __version__

    p = Path(path) if path else default_path(method)
    if not p.exists():
        raise TunedFileError(f"no tuned pair: {p} does not exist. Make it with `{COMMANDS[method]}`, "
                             "or point to another file with --param tuned=path/to/file.json")
    t = read(p, method)
    if t.dgbench_version != __version__ and not allow_stale:
        raise TunedFileError(
            f"{p} was tuned under dgbench {t.dgbench_version} (benchmark {t.benchmark_version}), this is dgbench "
            f"{__version__}: re-tune with `{COMMANDS[method]}`, or pass --param allow_stale=true to run with the old "
            "pair anyway (its results are then labelled with allow_stale=true)")
    return t
