"""Result files: the trial and iteration schemas, typed rows, reading, and a crash-safe store.

Layout under a results folder, one run per (setup, agent)::

    <setup>/<agent>.parquet              one row per trial (TRIAL_SCHEMA), sorted by trial_id
    <setup>/<agent>.iterations.parquet   one row per iteration (ITERATION_SCHEMA)
    <setup>/<agent>.run.json             the run's metadata (RunMeta), also in the parquet metadata
    <setup>/<agent>.parts/               part files while a run is in progress

Workers finish trials in any order and may be killed at any moment, so a run appends small
part files, each written to a temporary name, fsynced and renamed into place: a part either
exists whole or not at all. A part's iteration file is renamed before its trial file, so a
trial counts as done only once both are durable. `consolidate` merges the parts into the two
final files in the same way and only then deletes them, so a crash at any point loses nothing
and a rerun of `consolidate` finishes the job. This module needs pyarrow only: scoring never
needs the simulator.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import time
import uuid
from dataclasses import asdict, dataclass, fields
from dataclasses import field as _field
from pathlib import Path
from typing import Iterable, Mapping

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .. import __version__

OUTCOMES = ("success", "collision", "knocked_over", "end_of_trajectory", "timeout", "error")
CLOCKS = ("virtual", "wall")
META_KEY = b"dgbench.run"
TRIALS_SUFFIX = ".parquet"
ITERATIONS_SUFFIX = ".iterations.parquet"
RUN_SUFFIX = ".run.json"
PARTS_SUFFIX = ".parts"
STRETCHES_SUFFIX = ".stretches.jsonl"  # a run's cost ledger: one line per stretch of it (ResultStore.append_stretch)
PACKED = "-packed-"  # in a packed part's name: `<oldest timestamp>-packed-<hex>` (`ResultStore.pack`)
ITERATION_POLICIES = ("full", "sample", "none")  # which trials' iteration rows a run writes
SAMPLE_TRIALS = 50  # "sample": the first 50 trials of the suite (a reference set for tests and trace)
_NAME = re.compile(r"^[A-Za-z0-9_+\-][A-Za-z0-9_.+=%\-]*$")  # labels hold `=` (fixed_look_ahead=2_...) and %XX escapes (a path in a parameter)


def _column(type_: pa.DataType, doc: str):
    """A row field that is also a parquet column: its Arrow type and its documentation. A column
    is nullable exactly when its annotation allows None."""
    return _field(metadata={"arrow": type_, "doc": doc})


def _schema(row: type) -> pa.Schema:
    """The parquet schema of a row dataclass: its fields, in order, as columns."""
    return pa.schema([
        pa.field(f.name, f.metadata["arrow"], nullable=str(f.type).endswith("| None"), metadata={"doc": f.metadata["doc"]})
        for f in fields(row)
    ])


class ResultsError(ValueError):
    """A result file that cannot be used; the message names the file."""


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


# The two row types are the one definition of their columns: TRIAL_SCHEMA and ITERATION_SCHEMA
# are made from their fields (name, order, type, doc), so a column is added in one place.


@dataclass(frozen=True)
class TrialRow:
    """One trial's result; validated on construction so that bad rows never reach a file."""

    setup: str = _column(pa.string(), "setup name, e.g. blocks_3_6")
    trial_id: int = _column(pa.int32(), "trial index within the setup's frozen suite")
    agent: str = _column(pa.string(), "agent name")
    benchmark_version: str = _column(pa.string(), "scenario checksums + cost model + code version")
    clock: str = _column(pa.string(), "virtual | wall")
    outcome: str = _column(pa.string(), "one of " + ", ".join(OUTCOMES))
    success: bool = _column(pa.bool_(), "outcome == success")
    grasp_time: float | None = _column(pa.float64(), "simulated s when the object was lifted; null unless success")
    episode_time: float = _column(pa.float64(), "simulated s at the end of the episode")
    iterations: int = _column(pa.int32(), "grasping-loop iterations")
    t_agent: float = _column(pa.float64(), "s charged to the clock by the agent")
    t_prediction: float = _column(pa.float64(), "s charged by the pose predictor")
    t_ik: float = _column(pa.float64(), "s charged by IK")
    t_grasp_planning: float = _column(pa.float64(), "s charged by grasp planning")
    t_motion_planning: float = _column(pa.float64(), "s charged by motion planning")
    collision_checks: int = _column(pa.int64(), "collision checks in the episode")
    clipped_actions: int = _column(pa.int32(), "meta-parameters clipped into range")
    error: str | None = _column(pa.string(), "the error message; null unless outcome == error")
    seed: int = _column(pa.int64(), "the trial's seed")

    def __post_init__(self):
        _check(self.outcome in OUTCOMES, f"trial {self.trial_id}: outcome {self.outcome!r} not in {OUTCOMES}")
        _check(self.clock in CLOCKS, f"trial {self.trial_id}: clock {self.clock!r} not in {CLOCKS}")
        _check(bool(self.success) == (self.outcome == "success"),
               f"trial {self.trial_id}: success={self.success} contradicts outcome {self.outcome!r}")
        _check((self.grasp_time is not None) == (self.outcome == "success"),
               f"trial {self.trial_id}: grasp_time must be set exactly when the trial succeeded")
        _check((self.error is not None) == (self.outcome == "error"),
               f"trial {self.trial_id}: error must be set exactly when outcome is 'error'")

    @classmethod
    def of_error(cls, message: str, *, setup: str, trial_id: int, agent: str, benchmark_version: str, clock: str,
                 seed: int) -> TrialRow:
        """The row of a trial that gave no result (its episode died, hung or could not start):
        outcome ``error`` with `message`, and every measured column zero."""
        known = dict(setup=setup, trial_id=trial_id, agent=agent, benchmark_version=benchmark_version, clock=clock,
                     seed=seed, outcome="error", success=False, grasp_time=None, error=message)
        zero = {f.name: 0.0 if pa.types.is_floating(f.metadata["arrow"]) else 0 for f in fields(cls) if f.name not in known}
        return cls(**known, **zero)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class IterationRow:
    """One iteration of the grasping loop: what the agent chose and what it led to."""

    setup: str = _column(pa.string(), "setup name")
    trial_id: int = _column(pa.int32(), "trial index")
    agent: str = _column(pa.string(), "agent name")
    iteration: int = _column(pa.int32(), "iteration index within the trial, from 0")
    sim_time: float = _column(pa.float64(), "simulated s at the start of the iteration")
    look_ahead: float = _column(pa.float64(), "T_L as applied (s)")
    time_budget: float = _column(pa.float64(), "T_T as applied (s)")
    look_ahead_raw: float = _column(pa.float64(), "T_L as the agent returned it; may be NaN")
    time_budget_raw: float = _column(pa.float64(), "T_T as the agent returned it; may be NaN")
    grasp_index: int = _column(pa.int8(), "grasp chosen, -1 for none")
    grasp_ok: bool = _column(pa.bool_(), "a reachable grasp was found")
    plan_success: bool = _column(pa.bool_(), "the motion planner found a path")
    plan_time: float = _column(pa.float64(), "s charged to motion planning")
    plan_checks: int = _column(pa.int64(), "collision checks in planning")
    ee_target_distance: float = _column(pa.float64(), "m from the end effector to the target's estimated (perceived) position")
    predicted_distance: float = _column(pa.float64(), "m from the end effector to the target's predicted position")
    charged: float = _column(pa.float64(), "total s charged this iteration")

    def __post_init__(self):
        _check(-1 <= self.grasp_index <= 127, f"trial {self.trial_id}: grasp_index {self.grasp_index} outside [-1, 127]")

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


TRIAL_SCHEMA = _schema(TrialRow)
ITERATION_SCHEMA = _schema(IterationRow)


@dataclass(frozen=True)
class RunMeta:
    """What a run was asked to do; `n_trials` is what scoring calls the expected count."""

    setup: str
    agent: str
    benchmark_version: str
    clock: str
    agent_spec: str
    n_trials: int
    dgbench_version: str = __version__
    numerics: str = ""  # numerics.fingerprint() of the run's processes ("" in runs made before it existed)
    cost: str = ""  # the cost profile's name ("" in runs made before it was recorded: see benchmark_version)
    agent_params: dict = _field(default_factory=dict)  # the agent's converted parameters, for a rerun
    iterations: str = "full"  # ITERATION_POLICIES, or "mixed" when resumed under another policy
    agent_identity: str = ""  # plugins.identity of the agent's class ("" in runs made before it was recorded)
    # The sandbox's mechanisms the run's agent had (dgbench.confinement): names enforced and skipped, and
    # whether every required one was enforced. None: not recorded (runs made before it was), which is unknown,
    # not confined; an in-process run (--agent-process none) records confined false, skipped ["sandbox"].
    confinement_enforced: list | None = None
    confinement_skipped: list | None = None
    confined: bool | None = None

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True) + "\n"

    @classmethod
    def from_json(cls, text: str, source: object = "<string>") -> "RunMeta":
        try:
            d = json.loads(text)
            return cls(**{f.name: d[f.name] for f in fields(cls) if f.name in d})
        except (ValueError, TypeError, KeyError) as e:
            raise ResultsError(f"{source}: not a valid run file: {e}") from e


def keeps_iterations(policy: str, trial_id: int) -> bool:
    """Whether a run under `policy` stores trial `trial_id`'s iteration rows. The rows left out
    are regenerable bit for bit from the trial's seed (``dgbench trace`` reruns such a trial)."""
    if policy == "full":
        return True
    if policy == "sample":
        return trial_id < SAMPLE_TRIALS
    if policy == "none":
        return False
    raise ValueError(f"iterations policy {policy!r}: one of {', '.join(ITERATION_POLICIES)}")


# ---------------------------------------------------------------- tables and validation


def trials_table(rows: Iterable[TrialRow | Mapping], meta: RunMeta | None = None) -> pa.Table:
    """Rows (dataclasses or dicts with the schema's keys) as a TRIAL_SCHEMA table."""
    return _table(rows, TRIAL_SCHEMA, meta)


def iterations_table(rows: Iterable[IterationRow | Mapping], meta: RunMeta | None = None) -> pa.Table:
    return _table(rows, ITERATION_SCHEMA, meta)


def _table(rows, schema: pa.Schema, meta: RunMeta | None) -> pa.Table:
    dicts = [r if isinstance(r, Mapping) else r.to_dict() for r in rows]
    table = pa.Table.from_pylist(dicts, schema=schema).cast(schema)  # cast enforces non-null
    return _with_meta(table, meta)


def _with_meta(table: pa.Table, meta: RunMeta | None) -> pa.Table:
    if meta is None:
        return table.replace_schema_metadata(None)
    return table.replace_schema_metadata({META_KEY: meta.to_json().encode()})


def conform(table: pa.Table, schema: pa.Schema, source: object) -> pa.Table:
    """`table` in `schema`'s column order and types, or a ResultsError naming `source`."""
    names = set(table.schema.names)
    missing = [n for n in schema.names if n not in names]
    extra = sorted(names - set(schema.names))
    if missing or extra:
        raise ResultsError(f"{source}: columns do not match the schema (missing {missing}, unexpected {extra})")
    for field in schema:
        got = table.schema.field(field.name).type
        if got != field.type:
            raise ResultsError(f"{source}: column '{field.name}' has type {got}, expected {field.type}")
    try:
        table = table.select(schema.names).replace_schema_metadata(None).cast(schema)
    except (pa.ArrowInvalid, ValueError) as e:
        raise ResultsError(f"{source}: {e}") from e
    if schema is TRIAL_SCHEMA and table.num_rows:
        bad = set(table.column("outcome").to_pylist()) - set(OUTCOMES)
        if bad:
            raise ResultsError(f"{source}: unknown outcome(s) {sorted(bad)}; expected one of {OUTCOMES}")
    return table


def read_table(path: str | os.PathLike, schema: pa.Schema = TRIAL_SCHEMA) -> pa.Table:
    """One parquet file, validated against `schema` (metadata dropped)."""
    if schema is TRIAL_SCHEMA and str(path).endswith(ITERATIONS_SUFFIX):  # a shell glob's usual slip
        trials = str(path)[: -len(ITERATIONS_SUFFIX)] + TRIALS_SUFFIX
        raise ResultsError(f"{path}: is a run's iteration table; name the run by its trial table, {trials}")
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as e:
        raise ResultsError(f"{path}: cannot read parquet: {e}") from e
    return conform(table, schema, path)


def is_run(trials_path: str | os.PathLike) -> bool:
    """Whether ``<setup>/<agent>.parquet`` (written or, while in parts, to come) is a run of the
    store: its run record ``<agent>.run.json`` lies beside it and names that folder as its setup.
    Other files under a results folder (evaluations, tuning tables, archived versions) are not."""
    meta = read_run_meta(trials_path)
    return meta is not None and meta.setup == Path(trials_path).parent.name


def trial_files(path_or_dir: str | os.PathLike) -> list[Path]:
    """The consolidated trial files of a run file or a results folder, sorted.

    A results folder holds runs as ``<setup>/<agent>.parquet`` beside their run records
    (`is_run`): exactly that depth is read, and only runs (parts and iteration files are not).
    """
    p = Path(path_or_dir)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise ResultsError(f"{p}: no such file or folder")
    return sorted(f for f in p.glob("*/*" + TRIALS_SUFFIX) if not f.name.endswith(ITERATIONS_SUFFIX) and is_run(f))


def read_trials(path_or_dir: str | os.PathLike) -> pa.Table:
    """All trial rows in a file, or in every trial file under a folder, concatenated."""
    tables = [read_table(f, TRIAL_SCHEMA) for f in trial_files(path_or_dir)]
    return pa.concat_tables(tables) if tables else TRIAL_SCHEMA.empty_table()


def read_iterations(path_or_dir: str | os.PathLike) -> pa.Table:
    """All iteration rows beside the trial files at or under a path."""
    tables = []
    for f in trial_files(path_or_dir):
        it = iterations_path_for(f)
        if it.exists():
            tables.append(read_table(it, ITERATION_SCHEMA))
    return pa.concat_tables(tables) if tables else ITERATION_SCHEMA.empty_table()


def one_run_file(path: str | os.PathLike) -> Path:
    """`path` as one run's trial file, or a ResultsError naming why it is not (a folder, missing)."""
    path = Path(path)
    if path.is_dir():
        raise ResultsError(f"{path}: a folder, not a run's trial file; give one (<setup>/<agent>.parquet)")
    if not path.exists():
        raise ResultsError(f"{path}: no such file; give a run's trial file (<setup>/<agent>.parquet)")
    return path


def iterations_path_for(trials_path: Path) -> Path:
    return trials_path.with_name(trials_path.name[: -len(TRIALS_SUFFIX)] + ITERATIONS_SUFFIX)


def run_path_for(trials_path: Path) -> Path:
    return trials_path.with_name(trials_path.name[: -len(TRIALS_SUFFIX)] + RUN_SUFFIX)


def read_run_meta(trials_path: str | os.PathLike) -> RunMeta | None:
    """The run.json beside a trial file, or None when there is none."""
    rp = run_path_for(Path(trials_path))
    return RunMeta.from_json(rp.read_text(), rp) if rp.exists() else None


# ---------------------------------------------------------------- durable writes


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # platforms without directory fds
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _tmp_name(final: Path) -> Path:
    return final.with_name(f".{final.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


def _atomic_write(final: Path, write) -> None:
    """Write via `write(file)` to a temporary sibling, fsync, and rename over `final`."""
    tmp = _tmp_name(final)
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(final.parent)


def write_parquet(table: pa.Table, path: Path) -> None:
    _atomic_write(path, lambda f: pq.write_table(table, f))


def write_text(text: str, path: Path) -> None:
    _atomic_write(path, lambda f: f.write(text.encode()))


# ---------------------------------------------------------------- the store


class ResultStore:
    """Appendable, crash-safe results of one (setup, agent) run under a results folder.

    `append` may be called from several processes at once (part names are unique); call
    `consolidate` when no writer is active, since it removes the parts and stray temporary
    files. The store keeps no state beyond its paths and the metadata passed in.
    """

    def __init__(self, directory: str | os.PathLike, setup: str, agent: str, meta: RunMeta | None = None):
        for what, name in (("setup", setup), ("agent", agent)):
            if not _NAME.match(name) or name.endswith((".iterations", ".run", ".stretches", PARTS_SUFFIX)):
                raise ValueError(f"{what} name {name!r} is not usable as a file name (letters, digits, _ . + - = %)")
        if meta is not None and (meta.setup, meta.agent) != (setup, agent):
            raise ValueError(f"run metadata is for {meta.setup}/{meta.agent}, not {setup}/{agent}")
        self.setup, self.agent, self.meta = setup, agent, meta
        self.folder = Path(directory) / setup
        self.trials_path = self.folder / f"{agent}{TRIALS_SUFFIX}"
        self.iterations_path = self.folder / f"{agent}{ITERATIONS_SUFFIX}"
        self.run_path = self.folder / f"{agent}{RUN_SUFFIX}"
        self.parts_dir = self.folder / f"{agent}{PARTS_SUFFIX}"
        self.stretches_path = self.folder / f"{agent}{STRETCHES_SUFFIX}"

    # -- what the run cost

    def append_stretch(self, record: dict) -> None:
        """One line of the run's ledger, ``<agent>.stretches.jsonl``: a stretch of the (resumed)
        run, the trials it ran and its wall time, so that what a run costs (and what regenerating
        it would) stays beside its rows. Not part of the rows: score and diff never read it."""
        self.folder.mkdir(parents=True, exist_ok=True)
        with open(self.stretches_path, "a") as f:
            f.write(json.dumps(record, sort_keys=True) + "\n")

    def read_stretches(self) -> list[dict]:
        """The ledger's stretches, oldest first (none for a run made before it existed)."""
        if not self.stretches_path.exists():
            return []
        return [json.loads(line) for line in self.stretches_path.read_text().splitlines() if line.strip()]

    # -- metadata

    def write_meta(self, meta: RunMeta | None = None) -> None:
        """Write run.json (the store's metadata unless another is given)."""
        meta = meta or self.meta
        if meta is None:
            raise ValueError("no run metadata to write")
        self.folder.mkdir(parents=True, exist_ok=True)
        write_text(meta.to_json(), self.run_path)

    def read_meta(self) -> RunMeta | None:
        return RunMeta.from_json(self.run_path.read_text(), self.run_path) if self.run_path.exists() else None

    # -- writing

    def append(self, trial_rows: Iterable[TrialRow | Mapping], iteration_rows: Iterable[IterationRow | Mapping] = ()) -> None:
        """Durably add finished trials and their iterations as one part."""
        trials = trials_table(trial_rows, self.meta)
        iters = iterations_table(iteration_rows, self.meta)
        if trials.num_rows == 0:
            if iters.num_rows:
                raise ValueError("iteration rows without their trial rows")
            return
        self._check_owner(trials, "trial")
        self._check_owner(iters, "iteration")
        ids = trials.column("trial_id").to_pylist()
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate trial ids in one append: {sorted({i for i in ids if ids.count(i) > 1})}")
        orphans = set(iters.column("trial_id").to_pylist()) - set(ids)
        if orphans:
            raise ValueError(f"iteration rows for trials not in this append: {sorted(orphans)}")
        self.parts_dir.mkdir(parents=True, exist_ok=True)
        stem = f"{time.time_ns():020d}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        write_parquet(iters, self.parts_dir / f"{stem}{ITERATIONS_SUFFIX}")
        write_parquet(trials, self.parts_dir / f"{stem}.trials{TRIALS_SUFFIX}")  # the commit

    def _check_owner(self, table: pa.Table, what: str) -> None:
        for col, want in (("setup", self.setup), ("agent", self.agent)):
            got = set(table.column(col).to_pylist())
            if got - {want}:
                raise ValueError(f"{what} rows for {col} {sorted(got - {want})} appended to the {self.setup}/{self.agent} store")

    # -- reading

    @contextlib.contextmanager
    def _parts_lock(self, exclusive: bool):
        """Readers of the parts (shared) against `pack` and `consolidate` (exclusive), which
        replace parts that a reader may have listed but not yet read. Appends need no lock
        (a new part appears whole). Without a parts folder there is nothing to guard, and a
        folder that cannot hold the lock file (read-only) is read unguarded."""
        if not self.parts_dir.is_dir():
            yield
            return
        try:
            f = open(self.folder / f".{self.agent}.parts.lock", "a+b")
        except OSError:
            if exclusive:
                raise
            yield
            return
        with f:
            fcntl.flock(f, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
            yield  # the lock goes with the file's closing

    def _trial_parts(self) -> list[Path]:
        """Committed parts, oldest first (names start with a nanosecond timestamp)."""
        if not self.parts_dir.is_dir():
            return []
        return sorted(self.parts_dir.glob(f"*.trials{TRIALS_SUFFIX}"))

    def has_parts(self) -> bool:
        """Trials appended since the last consolidation?"""
        return bool(self._trial_parts())

    @staticmethod
    def _iterations_of(part: Path) -> Path:
        return part.with_name(part.name[: -len(f".trials{TRIALS_SUFFIX}")] + ITERATIONS_SUFFIX)

    def done_ids(self) -> set[int]:
        """Trial ids already durably recorded, in the final file or in parts."""
        with self._parts_lock(exclusive=False):
            sources = self._trial_parts()
            if self.trials_path.exists():
                sources.insert(0, self.trials_path)
            done: set[int] = set()
            for src in sources:
                try:
                    done.update(pq.read_table(src, columns=["trial_id"]).column("trial_id").to_pylist())
                except (OSError, pa.ArrowException) as e:
                    raise ResultsError(f"{src}: cannot read parquet: {e}") from e
        return done

    def read_trials(self) -> pa.Table:
        """The trial rows as consolidation would write them (final file and parts), iterations unread."""
        with self._parts_lock(exclusive=False):
            sources = [(read_table(self.trials_path), ITERATION_SCHEMA.empty_table())] if self.trials_path.exists() else []
            sources += [(read_table(part), ITERATION_SCHEMA.empty_table()) for part in self._trial_parts()]
        return _merge(sources)[0]

    def read(self) -> tuple[pa.Table, pa.Table]:
        """(trials, iterations) as consolidation would write them, without writing anything."""
        with self._parts_lock(exclusive=False):
            return self._read()

    def _read(self) -> tuple[pa.Table, pa.Table]:
        sources: list[tuple[pa.Table, pa.Table]] = []
        if self.trials_path.exists():
            it = read_table(self.iterations_path, ITERATION_SCHEMA) if self.iterations_path.exists() else ITERATION_SCHEMA.empty_table()
            sources.append((read_table(self.trials_path), it))
        for part in self._trial_parts():
            ip = self._iterations_of(part)
            it = read_table(ip, ITERATION_SCHEMA) if ip.exists() else ITERATION_SCHEMA.empty_table()
            sources.append((read_table(part), it))
        return _merge(sources)

    # -- packing and consolidation

    def pack(self) -> Path | None:
        """Merge the parts present now into one `<oldest timestamp>-packed-…` part; return it.

        Safe beside active writers: their new parts are left alone, the packed part is written
        (iterations first, then trials) before the parts it replaces are deleted, and a crash
        in between leaves two copies of the same rows, which the merge rule reads as one. A run
        of thousands of one-trial parts becomes two small files that a repository can carry
        from one machine to the next, so that a long run resumes where it stopped.
        """
        with self._parts_lock(exclusive=True):
            return self._pack()

    def _pack(self) -> Path | None:
        parts = self._trial_parts()
        if not parts:
            return None
        if len(parts) == 1 and PACKED in parts[0].name:
            return parts[0]
        sources = []
        for part in parts:
            ip = self._iterations_of(part)
            sources.append((read_table(part), read_table(ip, ITERATION_SCHEMA) if ip.exists() else ITERATION_SCHEMA.empty_table()))
        trials, iters = _merge(sources)
        # Named by the oldest part's timestamp, so that it sorts before the parts still to come.
        stem = f"{parts[0].name.split('-')[0]}{PACKED}{uuid.uuid4().hex[:8]}"
        packed = self.parts_dir / f"{stem}.trials{TRIALS_SUFFIX}"
        write_parquet(iters, self._iterations_of(packed))
        write_parquet(trials, packed)  # the commit, as in append
        for part in parts:  # the rows now live in the packed part: delete the old copies
            # The trials file first: it is what makes a part count, so a kill in between
            # leaves an orphan iterations file (ignored, removed by consolidate), never a
            # part whose trials would win the merge without their iterations.
            part.unlink(missing_ok=True)
            self._iterations_of(part).unlink(missing_ok=True)
        _fsync_dir(self.parts_dir)
        return packed

    def consolidate(self) -> tuple[pa.Table, pa.Table]:
        """Merge parts into the final files (sorted, first copy of a trial wins); return them.

        Order matters for crash safety: the iteration file is replaced first, then the trial
        file, then the parts are deleted. After a crash between any two steps, the merge rule
        (iterations come from the same source as the trial row kept) gives the same result.
        """
        with self._parts_lock(exclusive=True):  # a pack (the campaign's commit) may be under way
            parts = self._trial_parts()
            trials, iters = self._read()
            meta = self.meta or self.read_meta()
            self.folder.mkdir(parents=True, exist_ok=True)
            write_parquet(_with_meta(iters, meta), self.iterations_path)
            write_parquet(_with_meta(trials, meta), self.trials_path)
            if self.parts_dir.is_dir():
                for part in parts:
                    part.unlink(missing_ok=True)
                for leftover in self.parts_dir.iterdir():  # orphan iteration parts, stray temporaries
                    leftover.unlink(missing_ok=True)
                self.parts_dir.rmdir()
        for final in (self.trials_path, self.iterations_path, self.run_path):
            for tmp in self.folder.glob(f".{final.name}.*.tmp"):
                tmp.unlink(missing_ok=True)
        _fsync_dir(self.folder)
        return trials, iters


def _merge(sources: list[tuple[pa.Table, pa.Table]]) -> tuple[pa.Table, pa.Table]:
    """Keep each trial_id's first row across sources, with that source's iterations."""
    seen: set[int] = set()
    kept_trials, kept_iters = [], []
    for trials, iters in sources:
        ids = trials.column("trial_id").to_pylist()
        keep, mine = [], set()
        for i, tid in enumerate(ids):
            if tid not in seen:
                seen.add(tid)
                mine.add(tid)
                keep.append(i)
        kept_trials.append(trials.take(pa.array(keep, pa.int64())))
        if iters.num_rows and mine:
            mask = pc.is_in(iters.column("trial_id"), value_set=pa.array(sorted(mine), pa.int32()))
            kept_iters.append(iters.filter(mask))
    trials = pa.concat_tables(kept_trials) if kept_trials else TRIAL_SCHEMA.empty_table()
    iters = pa.concat_tables(kept_iters) if kept_iters else ITERATION_SCHEMA.empty_table()
    trials = trials.sort_by([("trial_id", "ascending")])
    iters = iters.sort_by([("trial_id", "ascending"), ("iteration", "ascending")])
    return trials, iters
