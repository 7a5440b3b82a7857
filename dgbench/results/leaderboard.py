"""LEADERBOARD.md, the one writer of it: dgbench's scores shaped like the paper's table, the
paired comparisons, what the tuned and trained baselines are, and the paper's own numbers.

`dgbench score` writes it from scores.parquet. The tuned pairs are read here from their files
(`dgbench.api.tuned`); the trained meta-controllers come as `TrainedNote`s, which
`dgbench.learning.mc_record.leaderboard_notes` reads from the checkpoints (scoring never
imports learning, which needs torch).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import pyarrow as pa

from ..api.tuned import METHODS, TunedFileError, default_path, protocol_text, read
from .score import (
    PAPER_NAMES,
    SETUP_TITLES,
    _agents_in_order,
    _rate,
    _setups_in_order,
    _suite_text,
    _time,
    excluded_files,
)
from .store import write_text

PAPER_HEADING = "## Paper (Jia et al.), their simulator — reference only, not comparable"


def load_paper_table() -> dict:
    """The paper's results table, shipped as package data (reference only)."""
    return json.loads(resources.files("dgbench").joinpath("data/paper_table1.json").read_text())


def _grid(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + [":---:"] * (len(header) - 1)) + "|"]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


def _title(setup: str) -> str:
    return f"{SETUP_TITLES[setup]} (`{setup}`)" if setup in SETUP_TITLES else f"`{setup}`"


def _ours(scores: pa.Table) -> list[str]:
    rows = scores.to_pylist()
    cells = {(r["setup"], r["agent"]): r for r in rows}
    setups = _setups_in_order(r["setup"] for r in rows)
    header = ["Agent"]
    for s in setups:
        header += [f"{_title(s)}<br>success rate [95% CI]", f"{_title(s)}<br>grasping time (s)"]
    body = []
    for agent in _agents_in_order(r["agent"] for r in rows):
        line = [f"`{agent}`"]
        for s in setups:
            r = cells.get((s, agent))
            if r is None:
                line += ["—", "—"]
                continue
            mark = ("" if r["complete"] else " †") + (" ‡" if r.get("confined") is False else "")
            line += [_rate(r["success_rate"], r["ci_low"], r["ci_high"]) + mark + f"<br>n = {r['n_trials']}",
                     _time(r["grasp_time_mean"], r["grasp_time_std"])]
        body.append(line)
    return _grid(header, body)


def _versions(scores: pa.Table) -> list[str]:
    rows = scores.to_pylist()
    versions = sorted({r["benchmark_version"] or "unknown" for r in rows})
    clocks = sorted({r["clock"] or "unknown" for r in rows})
    if len(versions) == 1:
        out = [f"Benchmark version: `{versions[0]}`."]
    else:
        out = ["Benchmark version per setup (never mixed within a setup):", ""]
        for s in _setups_in_order(r["setup"] for r in rows):
            vs = sorted({r["benchmark_version"] or "unknown" for r in rows if r["setup"] == s})
            if vs:
                out.append(f"- `{s}`: `{vs[0]}`")
        out.append("")
    suites = [_suite_text(s, sorted({r["benchmark_version"] or "" for r in rows if r["setup"] == s}))
              for s in _setups_in_order(r["setup"] for r in rows)]
    out += ["Suites: " + "; ".join(t for t in suites if t) + "."] if any(suites) else []
    if len(clocks) == 1:
        out.append(f"Clock: `{clocks[0]}`.")
    else:
        out.append("Clocks differ between runs: " + ", ".join(
            f"`{r['setup']}/{r['agent']}` {r['clock']}" for r in rows) + ".")
    return out


def _paper(paper_table: dict) -> list[str]:
    by = {(r["setup"], r["agent"]): r for r in paper_table["rows"]}
    agents = _agents_in_order(r["agent"] for r in paper_table["rows"])
    setups = [s for s in _setups_in_order(r["setup"] for r in paper_table["rows"]) if any(k[0] == s for k in by)]
    header = ["Method"]
    for s in setups:
        header += [f"{_title(s)}<br>success rate", f"{_title(s)}<br>grasping time (s)"]
    body = []
    for a in agents:
        line = [f"{PAPER_NAMES.get(a, a)} (`{a}`)"]
        for s in setups:
            r = by.get((s, a))
            line += ["—", "—"] if r is None else [
                f"{r['success_rate']:.3f}", f"{r['grasp_time_mean_s']:.2f} ± {r['grasp_time_std_s']:#.4g}"]
        body.append(line)
    out = [
        PAPER_HEADING, "",
        f"Source: {paper_table.get('source', 'the paper')}. "
        f"Each cell is over {paper_table.get('trials_per_cell', '?')} trials in the authors' own simulator and "
        "pipeline; the numbers are shown for orientation only and cannot be compared with the table above.",
    ]
    if paper_table.get("note"):
        out += ["", f"> {paper_table['note']}"]
    out += [""] + _grid(header, body)
    pairs = paper_table.get("paper_fixed_pairs") or {}
    if pairs:
        out += ["", "The paper's tuned fixed meta-parameters: " + "; ".join(
            f"`{a}` T_L = {p['look_ahead_s']} s, T_T = {p['time_budget_s']} s" for a, p in pairs.items()) + "."]
    return out


def leaderboard_markdown(scores: pa.Table, paper_table: dict | None = None, tuned: Mapping[str, Path] | None = None,
                         trained: Mapping[str, TrainedNote] | None = None, figure: str | None = None,
                         paired_table: pa.Table | None = None) -> str:
    """LEADERBOARD.md: dgbench's scores shaped like the paper's table, the ``figure`` (a path
    relative to the file) if given, the paired comparisons (``paired_table``, `paired`) if
    given, the tuned pairs (``tuned``: method -> tuned file, `tuned_lines`) and the trained
    meta-controllers (``trained``, `trained_lines`) if given, then the paper's own numbers."""
    out = [
        "<!-- Generated by `dgbench score` from scores.parquet. Do not edit by hand: rerun `dgbench score`. -->",
        "",
        "# dgbench leaderboard",
        "",
        "_Generated by `dgbench score`; do not edit this file by hand._",
        "",
    ]
    if scores.num_rows == 0:
        out += ["No results yet."]
    else:
        out += _versions(scores) + [""] + _ours(scores) + [""]
        out += [
            "Success rate: successes over all trials of the run (errors count as failures), with the 95 % "
            "Wilson score interval; n: the trials scored (the first n of the setup's frozen trials). Grasping time: mean ± sample standard deviation over **successful trials "
            "only**. — : no results.",
        ]
        if figure:
            out += ["", f"![Success rate and grasping time per setup and agent]({figure})"]
        incomplete = [r for r in scores.to_pylist() if not r["complete"]]
        if incomplete:
            out += ["", "† Incomplete runs (not yet comparable):", ""]
            for r in incomplete:
                expected = r["n_expected"] if r["n_expected"] is not None else "unknown (no run.json)"
                out.append(f"- `{r['setup']}/{r['agent']}`: {r['n_trials']} of {expected} trials")
        out += _confinement_lines(scores)
    if paired_table is not None and paired_table.num_rows:
        out += [""] + _paired_markdown(paired_table)
    excluded = excluded_files(scores)
    if excluded:
        out += ["", "Excluded for a mismatched benchmark version:", ""] + [f"- `{p}`" for p in excluded]
    notes = tuned_lines(tuned) if tuned is not None else []
    if trained is not None:
        notes += ([""] if notes else []) + trained_lines(trained)
    if notes:
        out += [""] + notes
    if paper_table is not None:
        out += ["", ""] + _paper(paper_table)
    return "\n".join(out) + "\n"


def _confinement_lines(scores: pa.Table) -> list[str]:
    """‡ and the runs it marks: not fully confined (run.json's ``confined`` false); then one note
    for the runs that recorded nothing of their sandbox (unknown, so neither marked nor vouched for)."""
    rows = scores.to_pylist()
    out = []
    loose = [r for r in rows if r.get("confined") is False]
    if loose:
        out += ["", "‡ Not fully confined: the agent ran without some of the sandbox's mechanisms (`dgbench run "
                "--allow-unconfined`, or in-process with `--agent-process none`; docs/sandbox.md), so its process could "
                "reach what a confined agent cannot:", ""]
        for r in loose:
            skipped = [m.strip() for m in (r.get("confinement_skipped") or "").split(",") if m.strip()]
            what = "in-process, no sandbox" if skipped == ["sandbox"] else "without " + ", ".join(f"`{m}`" for m in skipped)
            out.append(f"- `{r['setup']}/{r['agent']}`: {what}")
    unknown = [r for r in rows if r.get("confined") is None]
    if unknown:
        who = ("none of these runs recorded" if len(unknown) == len(rows) else
               ", ".join(f"`{r['setup']}/{r['agent']}`" for r in unknown) + " did not record")
        out += ["", f"Confinement: {who} which sandbox mechanisms its agent ran with (made before dgbench stored them "
                "in run.json), so whether it ran fully confined is unknown; such a score carries no mark."]
    return out


def _paired_markdown(paired_table: pa.Table) -> list[str]:
    rows = paired_table.to_pylist()
    against = rows[0]["against"]
    out = [f"## Paired comparisons against `{against}`", "",
           f"On the trials both ran: the difference in success rate with its 95 % Newcombe paired interval; the "
           f"trials only the agent succeeded on and those only `{against}` succeeded on; McNemar's exact test on "
           "these two counts (p < 0.05 in bold).", ""]
    out += _grid(["setup", "agent", "n", "agent", against, "difference [95% CI]", "only the agent succeeded",
                  f"only {against} succeeded", "McNemar p"], [
        [_title(r["setup"]), f"`{r['agent']}`", str(r["n_common"]), f"{r['success_rate']:.3f}",
         f"{r['success_rate_against']:.3f}", f"{r['difference']:+.3f} [{r['ci_low']:+.3f}, {r['ci_high']:+.3f}]",
         str(r["b"]), str(r["c"]), f"**{r['mcnemar_p']:.3g}**" if r["mcnemar_p"] < 0.05 else f"{r['mcnemar_p']:.3g}"]
        for r in rows])
    return out


def write_leaderboard(path: str | os.PathLike, scores: pa.Table, paper_table: dict | None = None,
                      tuned: Mapping[str, Path] | None = None, trained: Mapping[str, TrainedNote] | None = None,
                      figure: str | None = None, paired_table: pa.Table | None = None) -> str:
    """Write LEADERBOARD.md atomically and return its text."""
    text = leaderboard_markdown(scores, paper_table, tuned, trained, figure, paired_table)
    write_text(text, Path(path))
    return text


# ---------------------------------------------------------------- the baselines' notes


def tuned_lines(paths: Mapping[str, Path] | None = None) -> list[str]:
    """Markdown lines naming each tuned pair and its protocol (reduced or the paper's).

    Missing files are said to be missing; nothing here raises for them.
    """
    paths = paths or {m: default_path(m) for m in METHODS}
    out = ["Tuned fixed pairs (the `grid_search` and `bo` agents; `online_ik` and `online_reachability` "
           "take their time budget from the grid search):", ""]
    for method, path in paths.items():
        try:
            t = read(path, method)
        except TunedFileError as e:  # the file's name relative to the package, not this machine's path
            out.append(f"- `{method}`: not tuned yet ({str(e).replace(str(path), f'dgbench/data/tuned/{Path(path).name}')})")
            continue
        o = t.objective
        out.append(
            f"- `{method}`: T_L = {t.look_ahead:g} s, T_T = {t.time_budget:g} s on `{t.setup}` "
            f"(success rate {o.value:.3f} [{o.ci_low:.3f}, {o.ci_high:.3f}] over {o.n_trials:,} trials); "
            f"{protocol_text(method, t.protocol)}; `{t.command}`, {t.date}, benchmark `{t.benchmark_version}`")
    return out


@dataclass(frozen=True)
class TrainedNote:
    """What the leaderboard says of one shipped meta-controller: its checkpoint file (as the
    package names it) and its record, with the schedule and start told in words; or, without a
    record, why there is none."""

    file: str
    record: dict = field(default_factory=dict)
    schedule: str = ""
    start: str = ""
    problem: str = ""  # "not shipped yet", or why the file is not a checkpoint


def trained_lines(notes: Mapping[str, TrainedNote]) -> list[str]:
    """Markdown lines naming each shipped meta-controller (variant -> note), its training and schedule."""
    out = ["Trained meta-controllers (what the `mc_*` agents load by default):", ""]
    for variant, n in notes.items():
        if n.problem == "not shipped yet":
            out.append(f"- `mc_{variant}`: not shipped yet ({n.file})")
            continue
        if n.problem:
            out.append(f"- `mc_{variant}`: {n.problem}")
            continue
        r = n.record
        success = r.get("running_success")
        parts = [f"{int(r.get('episodes', 0)):,} episodes on `{r.get('setup', '?')}`", n.schedule, n.start,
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
        out.append(f"- `mc_{variant}` ({n.file}): " + "; ".join(parts))
    return out
