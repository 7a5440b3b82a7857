"""The record a trained meta-controller carries, read without torch.

A checkpoint of `dgbench train mc` (and the slim copy `dgbench train export-mc` ships as the
package's ``data/mc/<variant>.zip``) is a zip holding the actor's weights and ``dgbench_mc.json``:
the variant, its controls and fixed value, the schedule (``std_every``), where the policy
started (``init_mean``, ``mean_init``), episodes, steps, seed,
the running success rate, the command and commit that trained it and the dgbench version. The
``mc_*`` agents load the weights (`agents/mc.py`); the leaderboard names what is shipped from
here, with the schedule beside the paper's.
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


def leaderboard_lines(paths: dict[str, Path] | None = None) -> list[str]:
    """Markdown lines naming each shipped meta-controller, its training and schedule, for LEADERBOARD.md."""
    paths = paths or {v: shipped_path(v) for v in VARIANTS}
    out = ["Trained meta-controllers (what the `mc_*` agents load by default):", ""]
    for variant, path in paths.items():
        name = f"dgbench/data/mc/{Path(path).name}"
        if not Path(path).exists():
            out.append(f"- `mc_{variant}`: not shipped yet ({name})")
            continue
        try:
            r = read_record(path)
        except ValueError as e:
            out.append(f"- `mc_{variant}`: {str(e).replace(str(path), name)}")
            continue
        success = r.get("running_success")
        parts = [f"{int(r.get('episodes', 0)):,} episodes on `{r.get('setup', '?')}`", schedule_text(r), start_text(r),
                 f"seed {r.get('seed', '?')}"]
        if success is not None:
            parts.append(f"running success {float(success):.3f} over its last 1,000 training episodes")
        if r.get("cpu_seconds") is not None:
            since = int(r.get("cpu_seconds_from_episode", 0))
            parts.append(f"{float(r['cpu_seconds']) / 3600:.1f} core-hours" + (f" (from episode {since:,})" if since else ""))
        if r.get("command"):
            parts.append(f"`{r['command']}`")
        if r.get("commit"):
            parts.append(f"commit {str(r['commit'])[:10]}")
        if r.get("benchmark_version"):
            parts.append(f"benchmark `{r['benchmark_version']}`")
        elif r.get("dgbench_version"):
            parts.append(f"dgbench {r['dgbench_version']}")
        out.append(f"- `mc_{variant}` ({name}): " + "; ".join(parts))
    return out


__all__ = ["PAPER_EPISODES", "PAPER_STD_EVERY", "RECORD_NAME", "leaderboard_lines", "read_record", "schedule_text", "shipped_path", "start_text"]
