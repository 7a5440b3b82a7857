"""Outcome shares per object of a run: where an agent's failures come from.

The trial rows do not name the object (the schema is part of the benchmark version); the
frozen suite does, by trial id. For each object of the setup: the trials, the success rate
and the share of each outcome; then what the setup's success rate would be if some objects
(``--lift``, default: every object below the rate) reached a given rate (``--if-at``), to size
how much of a gap they explain.

    python benchmarks/outcomes_by_object.py results/household/grid_search.parquet --if-at 0.69 \
        --lift bleach_cleanser --lift cracker_box
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import dgbench  # noqa: F401  first: it pins the numerics before numpy loads (dgbench/numerics.py)
from dgbench.results.store import OUTCOMES, read_trials
from dgbench.scenario.suites import load_setup


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("trials", type=Path, help="a run's trial parquet, results/<setup>/<agent>.parquet")
    ap.add_argument("--if-at", type=float, default=None, help="the setup's rate if the lifted objects reached this rate")
    ap.add_argument("--lift", action="append", default=None, help="an object to lift to --if-at (repeatable; default: all below it)")
    args = ap.parse_args()
    rows = read_trials(args.trials).to_pylist()
    if not rows:
        raise SystemExit(f"{args.trials}: no trials")
    setup = rows[0]["setup"]
    objects = {t.trial_id: t.object for t in load_setup(setup).trials}
    counts: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for r in rows:
        counts[objects[r["trial_id"]]][r["outcome"]] += 1
    shown = [o for o in OUTCOMES if any(c[o] for c in counts.values())]
    print(f"{args.trials} ({setup}, {len(rows)} trials)")
    print(f"{'object':22s} {'n':>5s} " + " ".join(f"{o:>17s}" for o in shown))
    for name, c in sorted(counts.items()):
        n = sum(c.values())
        print(f"{name:22s} {n:5d} " + " ".join(f"{c[o] / n:17.3f}" for o in shown))
    total = sum(c["success"] for c in counts.values()) / len(rows)
    print(f"{'all':22s} {len(rows):5d} success {total:.3f}")
    if args.if_at is not None:
        unknown = sorted(set(args.lift or ()) - set(counts))
        if unknown:
            raise SystemExit(f"--lift {', '.join(unknown)}: not an object of {setup} ({', '.join(sorted(counts))})")
        lift = set(args.lift) if args.lift else {name for name, c in counts.items() if c["success"] < args.if_at * sum(c.values())}
        lifted = sum(max(c["success"], args.if_at * sum(c.values())) if name in lift else c["success"]
                     for name, c in counts.items()) / len(rows)
        print(f"with {', '.join(sorted(lift)) or 'no object'} at {args.if_at:.3f}: success {lifted:.3f} ({lifted - total:+.3f})")


if __name__ == "__main__":
    main()
