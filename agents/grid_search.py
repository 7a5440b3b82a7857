"""The paper's Grid-search baseline: the fixed pair that won `dgbench tune grid`, read from its tuned file.

The pair is not written here: it is dgbench's own result, read at construction from
``dgbench/data/tuned/grid_search.json`` (package data) or from ``--param tuned=path.json``.
The paper found (2 s, 1 s) in its simulator; that value is never used as a silent default.
Without the file the agent refuses to start, naming the file and the command that makes it.

Benchmark version. A tuned file records the dgbench version it was tuned under (every change
to what an episode does bumps it). A file of another version is refused: the pair that was
best then need not be best now, and a ``grid_search`` row must mean "tuned on this benchmark".
``--param allow_stale=true`` runs it anyway; that parameter is part of the results' label
(``grid_search_allow_stale=true``), so such rows never pass for the tuned baseline. (The
agent sees the dgbench version only; the suite checksum and cost model in the full benchmark
version are checked by `dgbench tune`, which refuses to resume runs of another version.)

Note that the results of ``grid_search`` are named by the agent alone, not by its pair:
after re-tuning, move the old ``results/<setup>/grid_search.*`` away before running again.

Agents import only the agent API, so this module reads the few fields it needs itself (the
writer and the full validator are `dgbench.tuning.tuned`); `read_tuned` is shared with the
``bo``, ``online_ik`` and ``online_reachability`` agents.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from dgbench import __version__
from dgbench.agent import LOOK_AHEAD_RANGE, TIME_BUDGET_RANGE, Agent, MetaParams, Observation

FORMAT = "dgbench.tuned/1"
MAKE = {"grid_search": "dgbench tune grid --setup blocks_3_6", "bo": "dgbench tune bo --setup blocks_3_6"}


@dataclass(frozen=True)
class TunedPair:
    """What an agent needs from a tuned file."""

    look_ahead: float
    time_budget: float
    dgbench_version: str
    benchmark_version: str
    path: str


def default_tuned_path(method: str) -> Path:
    """The package's ``data/tuned/<method>.json`` (where `dgbench tune` writes by default)."""
    return Path(str(resources.files("dgbench").joinpath("data", "tuned", f"{method}.json")))


def _field(d: object, key: str, where: str, path: str) -> object:
    if not isinstance(d, dict) or key not in d:
        raise ValueError(f"{path}: malformed tuned file: missing field '{where}{key}'")
    return d[key]


def _seconds(pair: dict, key: str, bounds: tuple[float, float], path: str) -> float:
    v = _field(pair, key, "pair.", path)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and bounds[0] <= v <= bounds[1]):
        raise ValueError(f"{path}: malformed tuned file: 'pair.{key}' = {v!r}, expected seconds in "
                         f"[{bounds[0]:g}, {bounds[1]:g}]")
    return float(v)


def read_tuned(method: str, path: str | None = None, allow_stale: bool = False) -> TunedPair:
    """The tuned pair of `method` ("grid_search" or "bo") from `path` (default: the package's file).

    Raises ValueError (which the registry reports as the agent's error) naming the file and
    what to do when it is missing, malformed, of another method, or of another dgbench version.
    """
    where = str(path) if path else str(default_tuned_path(method))
    override = "--param tuned=path/to/file.json"
    p = Path(where)
    if not p.exists():
        raise ValueError(f"no tuned pair: {where} does not exist. Make it with `{MAKE[method]}`, "
                         f"or point to another file with {override}")
    try:
        raw = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{where}: malformed tuned file: not readable JSON ({e})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        got = raw.get("format") if isinstance(raw, dict) else type(raw).__name__
        raise ValueError(f"{where}: malformed tuned file: format {got!r}, expected {FORMAT!r}")
    if raw.get("method") != method:
        raise ValueError(f"{where}: holds a {raw.get('method')!r} result, this agent needs {method!r} "
                         f"(made by `{MAKE[method]}`)")
    pair = _field(raw, "pair", "", where)
    tuned = TunedPair(
        _seconds(pair, "look_ahead", LOOK_AHEAD_RANGE, where),
        _seconds(pair, "time_budget", TIME_BUDGET_RANGE, where),
        str(_field(raw, "dgbench_version", "", where)),
        str(_field(raw, "benchmark_version", "", where)),
        where,
    )
    if tuned.dgbench_version != __version__ and not allow_stale:
        raise ValueError(
            f"{where} was tuned under dgbench {tuned.dgbench_version} (benchmark {tuned.benchmark_version}), "
            f"this is dgbench {__version__}: re-tune with `{MAKE[method]}`, or pass --param allow_stale=true "
            f"to run with the old pair anyway (its results are then labelled with allow_stale=true)")
    return tuned


class GridSearchAgent(Agent):
    """The pair found by `dgbench tune grid` on blocks_3_6 at every iteration (paper: Grid-search)."""

    name = "grid_search"
    method = "grid_search"

    def __init__(self, tuned: str | None = None, allow_stale: bool = False) -> None:
        self.tuned = read_tuned(self.method, tuned, allow_stale)
        self._params = MetaParams(self.tuned.look_ahead, self.tuned.time_budget)

    def act(self, obs: Observation) -> MetaParams:
        return self._params
