"""How much the machine's numerics change an episode's rows, and that the pin holds them.

Runs a few trials of fixed (2, 1) on blocks_3_6 in a fresh process per variant: the pinned
numerics (twice: the second must agree exactly), then each code path that differs between
machines switched on this one: OpenBLAS's Sandybridge kernels (AVX without FMA), numpy
without its AVX2 loops, glibc's libm without FMA. It counts the trial and iteration rows that
differ from the first run's, prints a table and writes results/bench/numerics.json.

    python benchmarks/numerics.py --trials 1,2,7
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

VARIANTS = {
    "pinned": {},
    "pinned, again": {},
    "OpenBLAS Sandybridge kernels": {"OPENBLAS_CORETYPE": "Sandybridge"},
    "numpy without AVX2 loops": {"NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR"},
    "glibc libm without FMA": {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX,-FMA4"},
}


def _child(out: str, trial_ids: list[int]) -> None:
    """Runs the trials through the runner's own worker and pickles their rows."""
    from dgbench.plugins import prepare_agent
    from dgbench.runner import LocalPool, RunSpec

    agent = prepare_agent("fixed", {"look_ahead": 2, "time_budget": 1})
    spec = RunSpec("blocks_3_6", agent)
    rows = {o.trial_id: (o.row.to_dict(), [r.to_dict() for r in o.iterations]) for o in LocalPool(1).run(spec, trial_ids)}
    Path(out).write_bytes(pickle.dumps(rows))


def _same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and a != a and b != b)


def _differing(base: dict, other: dict) -> tuple[int, int, int]:
    trials = iterations = total = 0
    for t, (row, its) in base.items():
        orow, oits = other[t]
        trials += any(not _same(row[k], orow[k]) for k in row)
        total += len(its)
        iterations += abs(len(its) - len(oits)) + sum(any(not _same(a[k], b[k]) for k in a) for a, b in zip(its, oits))
    return trials, iterations, total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", default="1,2,7", help="comma-separated trial ids of blocks_3_6")
    ap.add_argument("--json", type=Path, default=Path("results/bench/numerics.json"))
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    ids = [int(x) for x in args.trials.split(",")]
    if args.child:
        return _child(args.child, ids)
    from rich.console import Console
    from rich.table import Table

    from dgbench.numerics import PINNED, fingerprint

    figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        rows = {}
        for name, env in VARIANTS.items():
            path = Path(tmp) / f"{len(rows)}.pkl"
            child_env = {**os.environ, **PINNED, **env}
            subprocess.run([sys.executable, __file__, "--trials", args.trials, "--child", str(path)], env=child_env,
                           check=True, stderr=subprocess.DEVNULL)
            rows[name] = pickle.loads(path.read_bytes())
        base = rows["pinned"]
        for name in VARIANTS:
            t, i, n = _differing(base, rows[name])
            figures[name] = {"env": VARIANTS[name], "trials_differing": t, "iteration_rows_differing": i, "iteration_rows": n}
    table = Table(title=f"fixed (2, 1), blocks_3_6, trials {args.trials}: rows that differ from the pinned run's")
    for col in ("variant", "trial rows", "iteration rows"):
        table.add_column(col, justify="left" if col == "variant" else "right")
    for name, f in figures.items():
        table.add_row(name, f"{f['trials_differing']} of {len(ids)}", f"{f['iteration_rows_differing']} of {f['iteration_rows']}")
    Console().print(table)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"command": "python benchmarks/numerics.py --trials " + args.trials,
                                     "pinned": fingerprint(), "variants": figures}, indent=1) + "\n")
    print(f"figures written to {args.json}")


if __name__ == "__main__":
    main()
