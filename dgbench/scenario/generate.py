"""Building scenario suites in worker processes, each with its own robot collision checker.

Trial k of a suite depends only on (setup, suite seed, k), so trials are generated in chunks in
any order by any number of processes, then assembled in order: the bytes do not depend on the
worker count. The checker comes from the caller (`dgbench make-scenarios` passes the simulator's
`dgbench.sim.clearance.RobotClearance`): scenarios sit below the simulator and never import it.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..seeding import eval_seed, random_suite_seed
from . import format as scenario_format
from .format import Scenario, ScenarioError
from .setups import SEED_FILE, SETUPS, SUITE_SEED, RobotChecker, generate_trial

CHUNK = 50


@dataclass(frozen=True)
class SuiteOutcome:
    setup: str
    path: Path
    trials: int
    checksum: str
    status: str  # written | identical | differs | missing


_WORKER_CHECKER = None  # one per worker process, built by the pool initialiser


def _init_worker(checker_factory: Callable[[], RobotChecker]) -> None:
    global _WORKER_CHECKER
    _WORKER_CHECKER = checker_factory()


def _chunk(setup: str, suite_seed: int, start: int, stop: int):
    spec = SETUPS[setup]
    return setup, start, [generate_trial(spec, k, eval_seed(setup, suite_seed, k), _WORKER_CHECKER) for k in range(start, stop)]


def build_suites(
    setups: list[str],
    out_dir: Path,
    checker_factory: Callable[[], RobotChecker],
    suite_seed: int = SUITE_SEED,
    n_trials: int | None = None,
    workers: int | None = None,
    check_only: bool = False,
    on_progress: Callable[[str, int], None] | None = None,
    hidden: bool = False,
) -> list[SuiteOutcome]:
    """Generates the setups' suites; writes them to `out_dir`, or with `check_only` compares them
    with the files already there, text for text. Each worker process calls `checker_factory`
    (picklable: a class or a module-level function) once for its robot checker. `hidden`: the
    files' headers say "hidden" instead of the seed (the caller keeps the seed elsewhere)."""
    workers = workers or os.cpu_count() or 1
    counts = {s: SETUPS[s].n_trials if n_trials is None else n_trials for s in setups}
    jobs = [(s, suite_seed, a, min(a + CHUNK, counts[s])) for s in setups for a in range(0, counts[s], CHUNK)]
    parts: dict[str, dict[int, list]] = {s: {} for s in setups}
    outcomes = []
    with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(checker_factory,)) as pool:
        futures = [pool.submit(_chunk, *j) for j in jobs]
        for f in futures:
            setup, start, trials = f.result()
            parts[setup][start] = trials
            if on_progress:
                on_progress(setup, len(trials))
            if sum(len(v) for v in parts[setup].values()) == counts[setup]:
                outcomes.append(_finish(setup, parts.pop(setup), suite_seed, out_dir, check_only, hidden))
    return outcomes


def _finish(setup: str, chunks: dict[int, list], suite_seed: int, out_dir: Path, check_only: bool, hidden: bool) -> SuiteOutcome:
    trials = tuple(t for start in sorted(chunks) for t in chunks[start])
    s = Scenario(setup, SETUPS[setup].generator_record(suite_seed, len(trials), hidden), trials).with_checksum()
    path = Path(out_dir) / f"{setup}.json.gz"
    text = scenario_format.dumps(s)
    if check_only:  # the decompressed text is compared: gzip's bytes may differ between zlib builds
        status = "missing" if not path.exists() else ("identical" if scenario_format.read_text(path) == text else "differs")
    else:
        scenario_format.write_text(path, text, private=hidden)
        status = "written"
    return SuiteOutcome(setup, path, len(trials), s.checksum, status)


def new_hidden_seed(out_dir: Path) -> int:
    """Draws a hidden suite's 128-bit seed and writes it to `out_dir`/SEED, readable by its owner
    only, before any trial is generated (an interrupted build resumes with ``--seed hidden``).
    A folder that already holds a seed is refused: its files were made with that one."""
    out_dir = Path(out_dir)
    out_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    path = out_dir / SEED_FILE
    seed = random_suite_seed()
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise ScenarioError(path, "this folder already holds a hidden suite's seed; add setups to it with `--seed hidden`, or pass another --out") from None
    with os.fdopen(fd, "w") as f:
        f.write(f"{seed}\n")
    return seed


def read_hidden_seed(out_dir: Path) -> int:
    """The seed `new_hidden_seed` wrote to `out_dir`/SEED."""
    path = Path(out_dir) / SEED_FILE
    try:
        text = path.read_text().strip()
    except FileNotFoundError:
        raise ScenarioError(path, "no such file: this folder holds no hidden suite (make one with `--seed random`)") from None
    if not text.isdigit():
        raise ScenarioError(path, f"not a seed (a non-negative integer): {text[:40]!r}")
    return int(text)
