"""The record a trained meta-controller carries, read without torch.

A checkpoint of `dgbench train mc` (and the slim copy `dgbench train export-mc` ships as the
package's ``data/mc/<variant>.zip``) is a zip holding the actor's weights and ``dgbench_mc.json``:
the variant, its controls and fixed value, the schedule (``std_every``), where the policy
started (``init_mean``, ``mean_init``), episodes, steps, seed,
the running success rate, the command and commit that trained it and the dgbench version. The
``mc_*`` agents load the weights (`agents/mc.py`, with `dgbench.learning.actor`); the
leaderboard names what is shipped from here, with the schedule beside the paper's. Standard
library only: the agents, ``dgbench list-agents`` and ``dgbench score`` read it without torch.
"""

from __future__ import annotations

import json
import zipfile
from importlib import resources
from pathlib import Path

RECORD_NAME = "dgbench_mc.json"  # the record's member in a checkpoint zip
VARIANTS = ("tl", "t", "l")
PAPER_STD_EVERY = 5000  # the paper's schedule: std from 1 down by 0.05 every 5,000 episodes ...
PAPER_EPISODES = 150_000  # ... to 0.05, then on to 150,000 episodes
SYMBOLS = {"look_ahead": "T_L", "time_budget": "T_T"}  # the paper's names of the two controls


def shipped_path(variant: str) -> Path:
    """The package's checkpoint of ``mc_<variant>`` (which may not exist yet)."""
    return Path(str(resources.files("dgbench").joinpath("data", "mc", f"{variant}.zip")))


def read_record(path: str | Path) -> dict:
    """The record inside a checkpoint zip; ValueError naming the file and what is wrong."""
    try:
        with zipfile.ZipFile(path) as z:
            return json.loads(z.read(RECORD_NAME))
    except (OSError, zipfile.BadZipFile, KeyError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a dgbench meta-controller checkpoint ({e})") from None


def schedule_text(record: dict) -> str:
    """The exploration schedule of a record, beside the paper's."""
    every = int(record.get("std_every", PAPER_STD_EVERY))
    text = f"std from 1 down by 0.05 every {every:,} episodes"
    if every == PAPER_STD_EVERY:
        return text + " (the paper's)"
    return text + f" (compressed {PAPER_STD_EVERY / every:g}x against the paper's {PAPER_STD_EVERY:,} and {PAPER_EPISODES:,} episodes)"


def start_text(record: dict) -> str:
    """Where the record's policy started (its action means, the choice the paper leaves open), after
    the value a one-control variant keeps fixed."""
    fixed = "; ".join(f"{SYMBOLS.get(k, k)} fixed at {v:g} s" for k, v in (record.get("fixed") or {}).items())
    if record.get("init_mean") == "tuned":
        means, controls = record.get("mean_init") or [], record.get("controls") or []
        names = [SYMBOLS.get(c, c) + " " for c in controls] if len(controls) == len(means) else [""] * len(means)
        values = ", ".join(f"{n}{v:g} s" for n, v in zip(names, means))
        start = f"started at the grid search's tuned {'pair' if len(means) > 1 else 'value'} ({values})"
    else:
        start = "started at the centre of the action box"
    return f"{fixed}; {start}" if fixed else start


def leaderboard_notes(paths: dict[str, Path] | None = None):
    """What LEADERBOARD.md says of each shipped meta-controller (`dgbench.results.leaderboard`
    writes it): its record and how it was trained, or why there is none. Nothing here raises
    for a missing or broken file."""
    from ..results.leaderboard import TrainedNote

    paths = paths or {v: shipped_path(v) for v in VARIANTS}
    notes = {}
    for variant, path in paths.items():
        name = f"dgbench/data/mc/{Path(path).name}"  # the package's name of it, not this machine's path
        if not Path(path).exists():
            notes[variant] = TrainedNote(name, problem="not shipped yet")
            continue
        try:
            r = read_record(path)
        except ValueError as e:
            notes[variant] = TrainedNote(name, problem=str(e).replace(str(path), name))
            continue
        notes[variant] = TrainedNote(name, r, schedule_text(r), start_text(r))
    return notes


__all__ = ["PAPER_EPISODES", "PAPER_STD_EVERY", "RECORD_NAME", "leaderboard_notes", "read_record", "schedule_text", "shipped_path", "start_text"]
