"""Row-by-row comparison of two runs: did a rerun reproduce the committed rows?

Under the virtual clock the same agent, trials and numerics give the same rows
(DESIGN.md, Determinism), so a rerun is checked by equality, field by field, on the trials
both runs hold; floats compare exactly (NaN equals NaN). Reads only parquet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from .store import (
    ITERATION_POLICIES,
    ITERATION_SCHEMA,
    TRIAL_SCHEMA,
    ResultsError,
    iterations_path_for,
    keeps_iterations,
    one_run_file,
    read_run_meta,
    read_table,
)


@dataclass
class RowDiff:
    """What differs between two runs on their common trials."""

    common: list[int]  # trial ids both runs hold
    only_a: list[int]
    only_b: list[int]
    compared: list[str]  # trial columns compared
    trials: dict[str, list[tuple[int, object, object]]] = field(default_factory=dict)  # column -> (trial, a, b)
    iteration_rows: int | None = None  # iteration rows compared (None: not both runs have them)
    iterations: dict[str, list[tuple[int, int, object, object]]] = field(default_factory=dict)  # column -> (trial, iteration, a, b)
    iteration_counts: list[tuple[int, int, int]] = field(default_factory=list)  # (trial, rows in a, rows in b) where unequal
    notes: list[str] = field(default_factory=list)  # why rows may differ (other numerics), or what was not compared

    @property
    def identical(self) -> bool:
        return bool(self.common) and not self.trials and not self.iterations and not self.iteration_counts


def same_value(a, b) -> bool:
    """Exact equality, NaN equal to NaN: what `dgbench diff` compares, field by field."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def diff_runs(a: str | Path, b: str | Path, ignore: tuple[str, ...] = (), iterations: bool = True) -> RowDiff:
    """Compare run files `a` and `b` on their common trial ids; `ignore` names columns left out
    (e.g. ``agent`` when a tuning cell is compared with the agent that ships its pair)."""
    a, b = one_run_file(a), one_run_file(b)
    unknown = [c for c in ignore if c not in TRIAL_SCHEMA.names and c not in ITERATION_SCHEMA.names]
    if unknown:
        raise ResultsError(f"--ignore {', '.join(unknown)}: no such column (trial columns: {', '.join(TRIAL_SCHEMA.names)})")
    rows_a = {r["trial_id"]: r for r in read_table(a, TRIAL_SCHEMA).to_pylist()}
    rows_b = {r["trial_id"]: r for r in read_table(b, TRIAL_SCHEMA).to_pylist()}
    common = sorted(rows_a.keys() & rows_b.keys())
    compared = [c for c in TRIAL_SCHEMA.names if c not in ignore]
    out = RowDiff(common, sorted(rows_a.keys() - rows_b.keys()), sorted(rows_b.keys() - rows_a.keys()), compared)
    for t in common:
        for c in compared:
            if not same_value(rows_a[t][c], rows_b[t][c]):
                out.trials.setdefault(c, []).append((t, rows_a[t][c], rows_b[t][c]))
    meta_a, meta_b = read_run_meta(a), read_run_meta(b)
    if meta_a is not None and meta_b is not None and meta_a.numerics != meta_b.numerics:
        out.notes.append(f"the runs were made with other numerics ({meta_a.numerics!r} vs {meta_b.numerics!r}): "
                         "rows agree to the last bit only between equal numerics (dgbench/numerics.py)")
    ia, ib = iterations_path_for(a), iterations_path_for(b)
    if iterations and not (ia.exists() and ib.exists()):
        out.notes.append("iteration rows not compared: " + " and ".join(str(p) for p in (ia, ib) if not p.exists()) + " missing")
    if iterations and ia.exists() and ib.exists():
        wanted = set(common)
        by_trial: list[dict[int, list[dict]]] = []
        for path in (ia, ib):
            rows: dict[int, list[dict]] = {}
            for r in read_table(path, ITERATION_SCHEMA).to_pylist():
                if r["trial_id"] in wanted:
                    rows.setdefault(r["trial_id"], []).append(r)
            by_trial.append(rows)
        columns = [c for c in ITERATION_SCHEMA.names if c not in ignore]
        out.iteration_rows = 0
        # A run made with --iterations sample or none stores some trials' rows or none: only the
        # trials whose rows both runs kept are compared (a "mixed" run: those it has rows of).
        def kept(meta, rows, t) -> bool:
            policy = meta.iterations if meta is not None else "full"
            return t in rows if policy not in ITERATION_POLICIES else keeps_iterations(policy, t)

        for t in common:
            if not (kept(meta_a, by_trial[0], t) and kept(meta_b, by_trial[1], t)):
                continue
            ra, rb = by_trial[0].get(t, []), by_trial[1].get(t, [])
            if len(ra) != len(rb):
                out.iteration_counts.append((t, len(ra), len(rb)))
            for x, y in zip(sorted(ra, key=lambda r: r["iteration"]), sorted(rb, key=lambda r: r["iteration"])):
                out.iteration_rows += 1
                for c in columns:
                    if not same_value(x[c], y[c]):
                        out.iterations.setdefault(c, []).append((t, x["iteration"], x[c], y[c]))
    return out
