"""Writing the tuned file a tuner leaves for its agent (the layout and its reader: `dgbench.api.tuned`).

Both tuners end the same way: the best pair they evaluated, with its score, becomes a `Tuned`
record (`tuned_record`), written atomically (`write`) where the agent reads it, unless that
would replace a result of more trials (`check_replace`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .. import __version__
from ..api.tuned import Objective, Protocol, Tuned, TunedFileError, _method, protocol_text, read
from .grid import PairScore, shown_path


def tuned_record(method: str, setup: str, best: PairScore, protocol: Protocol, clock: str, command: str,
                 summary: str | os.PathLike) -> Tuned:
    """The tuned-file record of a finished tuning: `best` and its score on the tuning trials,
    how it was found (`protocol`, `command`) and where its summary table lies."""
    b = best
    return Tuned(
        method=method, setup=setup, look_ahead=b.look_ahead, time_budget=b.time_budget,
        objective=Objective(b.success_rate, b.ci_low, b.ci_high, b.n_trials, b.grasp_time_mean, b.grasp_time_std),
        protocol=protocol, benchmark_version=b.benchmark_version, dgbench_version=__version__, clock=clock,
        command=command, summary=shown_path(summary),
    )


def write(tuned: Tuned, path: str | os.PathLike) -> Path:
    """Writes the file atomically (a temporary sibling renamed into place)."""
    path = Path(path)
    _method(tuned.method, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(tuned.to_dict(), indent=1) + "\n")
    os.replace(tmp, path)
    return path


def check_replace(path: str | os.PathLike, protocol: Protocol, force: bool = False) -> None:
    """Refuses to overwrite a tuned file made with more trials in all than `protocol` (a quick
    test run must not replace a real result), unless `force`. Called before a run and again
    before writing."""
    path = Path(path)
    if force or not path.exists():
        return
    try:
        old = read(path)
    except TunedFileError:
        return  # a broken file may be replaced
    if old.protocol.total_trials > protocol.total_trials:
        raise TunedFileError(
            f"{path} holds a result of {old.protocol.total_trials:,} trials ({protocol_text(old.method, old.protocol)}, "
            f"{old.date}); this run has {protocol.total_trials:,}: pass --tuned elsewhere, or --force to replace it")
