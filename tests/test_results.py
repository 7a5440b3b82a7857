"""Result files: schema round trip, validation that names the file, and a store that survives kill -9."""

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from dgbench.results.store import (
    ITERATION_SCHEMA,
    META_KEY,
    OUTCOMES,
    TRIAL_SCHEMA,
    IterationRow,
    ResultsError,
    ResultStore,
    RunMeta,
    TrialRow,
    read_iterations,
    read_table,
    read_trials,
    trials_table,
)

SETUP, AGENT = "blocks_3_6", "mc_tl"


def trial(tid, outcome="success", agent=AGENT, setup=SETUP, version="v1"):
    ok = outcome == "success"
    return TrialRow(
        setup=setup, trial_id=tid, agent=agent, benchmark_version=version, clock="virtual",
        outcome=outcome, success=ok, grasp_time=10.0 + tid if ok else None, episode_time=20.0 + tid,
        iterations=3, t_agent=0.003, t_prediction=0.0006, t_ik=0.01, t_grasp_planning=0.02,
        t_motion_planning=1.5, collision_checks=15000 + tid, clipped_actions=tid % 2,
        error="boom" if outcome == "error" else None, seed=2**40 + tid,
    )


def iters(tid, n=3, agent=AGENT, setup=SETUP):
    return [
        IterationRow(
            setup=setup, trial_id=tid, agent=agent, iteration=i, sim_time=0.5 * i, look_ahead=1.0,
            time_budget=0.5, look_ahead_raw=9.0, time_budget_raw=float("nan"), grasp_index=i - 1,
            grasp_ok=i > 0, plan_success=i == n - 1, plan_time=0.4, plan_checks=4000, ee_target_distance=0.3,
            predicted_distance=0.01, charged=0.45,
        )
        for i in range(n)
    ]


def meta(n=5, agent=AGENT, version="v1"):
    return RunMeta(setup=SETUP, agent=agent, benchmark_version=version, clock="virtual",
                   agent_spec=f"dgbench_agents.{agent}", n_trials=n)


def test_round_trip_through_the_store(tmp_path):
    store = ResultStore(tmp_path, SETUP, AGENT, meta())
    store.write_meta()
    rows = [trial(0), trial(1, "collision"), trial(2, "error"), trial(3, "knocked_over")]
    its = [r for t in rows for r in iters(t.trial_id)]
    store.append(rows[2:], [r for r in its if r.trial_id >= 2])
    store.append(rows[:2], [r for r in its if r.trial_id < 2])
    store.consolidate()

    table = read_trials(store.trials_path)
    assert table.schema.equals(TRIAL_SCHEMA)
    assert [TrialRow(**d) for d in table.to_pylist()] == rows
    back = read_iterations(store.trials_path).to_pylist()
    assert len(back) == len(its)
    for got, want in zip(back, its):
        assert got["time_budget_raw"] != got["time_budget_raw"]  # NaN survives
        assert {k: v for k, v in got.items() if k != "time_budget_raw"} == \
               {k: v for k, v in want.to_dict().items() if k != "time_budget_raw"}
    stored = json.loads(pq.read_schema(store.trials_path).metadata[META_KEY])
    assert stored == json.loads(store.run_path.read_text()) and stored["n_trials"] == 5
    assert RunMeta.from_json(store.run_path.read_text()) == meta()
    assert not store.parts_dir.exists()


def test_rows_are_validated():
    with pytest.raises(ValueError, match="outcome"):
        trial(0, "exploded")
    with pytest.raises(ValueError, match="grasp_time"):
        TrialRow(**{**trial(0).to_dict(), "grasp_time": None})
    with pytest.raises(ValueError, match="error"):
        TrialRow(**{**trial(0, "error").to_dict(), "error": None})
    with pytest.raises(ValueError, match="contradicts"):
        TrialRow(**{**trial(0, "collision").to_dict(), "success": True})
    assert set(OUTCOMES) == {"success", "collision", "knocked_over", "end_of_trajectory", "timeout", "error"}


def test_the_schemas_are_the_row_fields_and_match_the_shipped_results():
    # One definition: each row dataclass's fields are its file's columns, in order, documented,
    # nullable exactly where the field allows None; and a committed run's files have that schema
    # (field docs included), so deriving the schema changed no byte of it.
    for row, schema in ((TrialRow, TRIAL_SCHEMA), (IterationRow, ITERATION_SCHEMA)):
        assert [f.name for f in dataclasses.fields(row)] == schema.names
        assert all(f.metadata[b"doc"] for f in schema)
    assert [f.name for f in TRIAL_SCHEMA if f.nullable] == ["grasp_time", "error"]
    assert not any(f.nullable for f in ITERATION_SCHEMA)
    shipped = Path(__file__).resolve().parent.parent / "results" / "blocks_3_6" / "grid_search.parquet"
    assert pq.read_schema(shipped).remove_metadata().equals(TRIAL_SCHEMA, check_metadata=True)
    assert pq.read_schema(shipped.with_name("grid_search.iterations.parquet")).remove_metadata().equals(
        ITERATION_SCHEMA, check_metadata=True)


def test_an_error_row_zeroes_every_measured_column():
    row = TrialRow.of_error("boom", setup=SETUP, trial_id=4, agent=AGENT, benchmark_version="v1", clock="virtual",
                            seed=7)
    d = row.to_dict()
    assert (d["outcome"], d["success"], d["grasp_time"], d["error"], d["seed"]) == ("error", False, None, "boom", 7)
    measured = [f for f in TRIAL_SCHEMA if (pa.types.is_integer(f.type) or pa.types.is_floating(f.type))
                and f.name not in ("trial_id", "seed", "grasp_time")]
    assert len(measured) == 9 and all(d[f.name] == 0 for f in measured)
    assert all(type(d[f.name]) is (float if pa.types.is_floating(f.type) else int) for f in measured)
    assert trials_table([row]).schema.equals(TRIAL_SCHEMA)


def test_read_trials_names_the_bad_file(tmp_path):
    good = ResultStore(tmp_path, SETUP, AGENT, meta())
    good.append([trial(0)], iters(0))
    good.consolidate()
    bad = tmp_path / SETUP / "bad.parquet"
    ResultStore(tmp_path, SETUP, "bad", meta(agent="bad")).write_meta()
    pq.write_table(trials_table([trial(1)]).drop_columns(["seed"]), bad)
    with pytest.raises(ResultsError, match=r"bad\.parquet.*missing \['seed'\]"):
        read_trials(tmp_path)
    wrong = trials_table([trial(1)]).set_column(1, "trial_id", pa.array(["1"]))
    pq.write_table(wrong, bad)
    with pytest.raises(ResultsError, match=r"bad\.parquet: column 'trial_id' has type string"):
        read_trials(tmp_path)


def test_read_trials_concatenates_and_skips_parts_and_iterations(tmp_path):
    for setup in ("blocks_3_6", "household"):
        s = ResultStore(tmp_path, setup, AGENT, RunMeta(setup, AGENT, "v1", "virtual", AGENT, 2))
        s.write_meta()
        s.append([trial(0, setup=setup), trial(1, "timeout", setup=setup)], iters(0, setup=setup))
        s.consolidate()
    pending = ResultStore(tmp_path, "blocks_7_9", AGENT)
    pending.append([trial(5, setup="blocks_7_9")])  # only a part: not a result file yet
    table = read_trials(tmp_path)
    assert table.num_rows == 4 and set(table.column("setup").to_pylist()) == {"blocks_3_6", "household"}
    assert read_iterations(tmp_path).num_rows == 6


def test_store_rejects_foreign_rows_and_bad_names(tmp_path):
    store = ResultStore(tmp_path, SETUP, AGENT)
    with pytest.raises(ValueError, match="agent"):
        store.append([trial(0, agent="other")])
    with pytest.raises(ValueError, match="not in this append"):
        store.append([trial(0)], iters(1))
    with pytest.raises(ValueError, match="duplicate"):
        store.append([trial(0), trial(0)])
    with pytest.raises(ValueError, match="file name"):
        ResultStore(tmp_path, SETUP, "../escape")


def test_done_ids_and_sorted_consolidation(tmp_path):
    store = ResultStore(tmp_path, SETUP, AGENT)
    assert store.done_ids() == set()
    for tid in (4, 1, 3):
        store.append([trial(tid)], iters(tid))
    assert store.done_ids() == {1, 3, 4}
    trials, its = store.consolidate()
    assert trials.column("trial_id").to_pylist() == [1, 3, 4]
    assert store.done_ids() == {1, 3, 4}
    store.append([trial(0)], iters(0))  # resuming after consolidation
    assert store.done_ids() == {0, 1, 3, 4}
    trials, its = store.consolidate()
    assert trials.column("trial_id").to_pylist() == [0, 1, 3, 4]
    assert its.column("trial_id").to_pylist() == [0] * 3 + [1] * 3 + [3] * 3 + [4] * 3


def test_pack_merges_the_parts_into_one_and_consolidates_to_the_same_rows(tmp_path):
    def stored(store):
        trials, its = store.read()
        return repr((trials.to_pylist(), its.to_pylist()))  # repr: NaN equals NaN

    store = ResultStore(tmp_path, SETUP, AGENT, meta())
    assert store.pack() is None
    store.append([trial(5)], iters(5))
    only = store.pack()  # one part is packed too, so that the campaign's commit carries it
    assert "-packed-" in only.name and store._trial_parts() == [only]
    assert store.pack() == only  # a packed part alone is left as it is
    for tid in (2, 9, 0):
        store.append([trial(tid)], iters(tid, n=tid + 1))
    before = stored(store)
    packed = store.pack()
    assert sorted(p.name for p in store.parts_dir.iterdir()) == sorted(
        [packed.name, packed.name.replace(".trials.parquet", ".iterations.parquet")])
    assert stored(store) == before and store.done_ids() == {0, 2, 5, 9}
    store.append([trial(1)], iters(1))  # a writer goes on beside packs
    assert store._trial_parts()[0] == packed  # the packed part sorts before the parts to come
    store.pack()
    assert len(store._trial_parts()) == 1
    trials, its = store.consolidate()
    assert trials.column("trial_id").to_pylist() == [0, 1, 2, 5, 9]
    assert its.column("trial_id").to_pylist() == [0] + [1] * 3 + [2] * 3 + [5] * 3 + [9] * 10


def test_a_pack_killed_before_it_deleted_the_parts_loses_and_duplicates_nothing(tmp_path):
    store = ResultStore(tmp_path, SETUP, AGENT, meta())
    for tid in (3, 1):
        store.append([trial(tid)], iters(tid))
    saved = tmp_path / "saved_parts"
    shutil.copytree(store.parts_dir, saved)
    store.pack()
    shutil.copytree(saved, store.parts_dir, dirs_exist_ok=True)  # the old parts are back beside the packed one
    assert len(store._trial_parts()) == 3
    trials, its = store.consolidate()
    assert trials.column("trial_id").to_pylist() == [1, 3] and its.num_rows == 6


@pytest.mark.parametrize("deletions", range(4))
def test_a_pack_killed_between_any_two_deletions_loses_no_iteration_row(tmp_path, monkeypatch, deletions):
    """The pack is killed after `deletions` of its four unlinks (two parts, two files each)."""
    store = ResultStore(tmp_path, SETUP, AGENT, meta())
    for tid in (3, 1):
        store.append([trial(tid)], iters(tid, n=tid + 2))
    before = store.read()
    done, unlink = [], Path.unlink

    def dying_unlink(self, missing_ok=False):
        if len(done) == deletions:
            raise KeyboardInterrupt("killed")
        done.append(self)
        unlink(self, missing_ok=missing_ok)

    monkeypatch.setattr(Path, "unlink", dying_unlink)
    with pytest.raises(KeyboardInterrupt):
        store.pack()
    monkeypatch.setattr(Path, "unlink", unlink)
    trials, its = store.read()
    assert repr((trials.to_pylist(), its.to_pylist())) == repr((before[0].to_pylist(), before[1].to_pylist()))
    trials, its = store.consolidate()
    assert its.column("trial_id").to_pylist() == [1] * 3 + [3] * 5


def test_a_pack_waits_for_readers_of_the_parts(tmp_path):
    """A reader lists the parts and then reads them; a pack from another process (the
    campaign's commit beside a running run) waits until the reader is done, so that no part
    vanishes between the listing and the reading."""
    store = ResultStore(tmp_path, SETUP, AGENT, meta())
    for tid in range(3):
        store.append([trial(tid)], iters(tid))
    ready = tmp_path / "ready"
    # The packer says when it asks for the lock (from inside the lock call, just before flock),
    # so that the wait below is spent by a packer that would delete at once without the lock.
    code = (f"import fcntl, pathlib; from dgbench.results import store; flock = fcntl.flock\n"
            f"def told(f, how):\n    pathlib.Path({str(ready)!r}).touch(); flock(f, how)\n"
            f"store.fcntl.flock = told\n"
            f"store.ResultStore({str(tmp_path)!r}, {SETUP!r}, {AGENT!r}).pack()")
    with store._parts_lock(exclusive=False):
        listed = store._trial_parts()
        # A process of its own, as the campaign's (a fork would inherit this lock's file).
        packer = subprocess.Popen([sys.executable, "-c", code])
        deadline = time.monotonic() + 60
        while not ready.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ready.exists()
        time.sleep(1.0)  # time enough to delete three parts, were it not waiting
        assert packer.poll() is None  # it waits for the lock
        assert store._trial_parts() == listed and all(p.exists() for p in listed)
    assert packer.wait(timeout=60) == 0
    assert len(store._trial_parts()) == 1 and store.done_ids() == {0, 1, 2}


def test_an_iteration_table_given_as_a_run_names_the_trial_table(tmp_path):
    store = ResultStore(tmp_path, SETUP, AGENT, meta())
    store.append([trial(0)], iters(0))
    store.consolidate()
    with pytest.raises(ResultsError, match=r"is a run's iteration table; name the run by its trial table, .*/mc_tl\.parquet$"):
        read_table(store.iterations_path)
    assert read_table(store.trials_path).num_rows == 1


def test_duplicates_keep_the_first_copy(tmp_path):
    store = ResultStore(tmp_path, SETUP, AGENT)
    store.append([trial(7)], iters(7, n=2))
    store.append([trial(7, "collision")], iters(7, n=5))
    trials, its = store.consolidate()
    assert trials.column("outcome").to_pylist() == ["success"]
    assert its.num_rows == 2  # the iterations of the copy kept, not a mixture


def test_crash_leftovers_lose_nothing_and_duplicate_nothing(tmp_path):
    store = ResultStore(tmp_path, SETUP, AGENT, meta())
    store.append([trial(0), trial(1)], iters(0) + iters(1))
    store.consolidate()
    old_trials = store.trials_path.read_bytes()

    store.append([trial(2)], iters(2))
    saved = tmp_path / "saved_parts"
    shutil.copytree(store.parts_dir, saved)
    store.consolidate()
    # Crash 1: after the iteration file was replaced but before the trial file was: restore the
    # old trial file and the parts. Crash 2: a temp file half written when the process died.
    # Crash 3: an iteration part whose trial part was never committed.
    store.trials_path.write_bytes(old_trials)
    shutil.copytree(saved, store.parts_dir)
    (store.parts_dir / ".00000000000000000009-1-deadbeef.trials.parquet.1.abcd.tmp").write_bytes(b"PAR1 trunc")
    (store.folder / f".{AGENT}.parquet.1.abcd.tmp").write_bytes(b"PAR1 trunc")
    pq.write_table(pa.Table.from_pylist([r.to_dict() for r in iters(9)], schema=ITERATION_SCHEMA),
                   store.parts_dir / "99999999999999999999-1-cafebabe.iterations.parquet")

    assert store.done_ids() == {0, 1, 2}
    trials, its = store.consolidate()
    assert trials.column("trial_id").to_pylist() == [0, 1, 2]
    assert its.column("trial_id").to_pylist() == [0] * 3 + [1] * 3 + [2] * 3
    assert read_trials(store.trials_path).num_rows == 3
    assert not store.parts_dir.exists() and not list(store.folder.glob(".*.tmp"))

    # Crash 4: after both files were replaced, before the parts were deleted.
    shutil.copytree(saved, store.parts_dir)
    trials, its = store.consolidate()
    assert trials.column("trial_id").to_pylist() == [0, 1, 2] and its.num_rows == 9


WRITER = """
import sys
from tests.test_results import ResultStore, trial, iters
store = ResultStore(sys.argv[1], "blocks_3_6", "mc_tl")
for tid in range(100000):
    store.append([trial(tid)], iters(tid, n=4))
"""


def test_kill_9_during_appends(tmp_path):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], cwd=root)
    store = ResultStore(tmp_path, SETUP, AGENT)
    deadline = time.monotonic() + 30
    try:
        while len(store.done_ids()) < 20 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    done = store.done_ids()
    assert len(done) >= 20
    trials, its = store.consolidate()
    ids = trials.column("trial_id").to_pylist()
    assert set(ids) == done and len(ids) == len(done)
    assert sorted(its.column("trial_id").to_pylist()) == sorted(ids * 4)


def test_only_runs_at_setup_depth_are_trial_files(tmp_path):
    """Artefacts beside the runs (predictor evaluation, tuning, archived versions) are not runs: a
    run is ``<setup>/<agent>.parquet`` beside a run record naming that setup."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from dgbench.results.store import trial_files

    for rel in ("blocks_3_6/fixed.parquet", "predictor/errors.parquet", "tuning/grid/blocks_3_6/fixed.parquet",
                "archive/dgbench-0.1.0/blocks_3_6/fixed.parquet", "blocks_3_6/fixed.iterations.parquet", "scores.parquet",
                "blocks_3_6/no_record.parquet", "tuning/fixed.parquet"):
        f = tmp_path / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table({"x": [1]}), f)
    for rel in ("blocks_3_6/fixed.run.json", "tuning/grid/blocks_3_6/fixed.run.json",
                "archive/dgbench-0.1.0/blocks_3_6/fixed.run.json", "tuning/fixed.run.json"):
        (tmp_path / rel).write_text(RunMeta("blocks_3_6", "fixed", "v1", "virtual", "fixed", 1).to_json())
    assert trial_files(tmp_path) == [tmp_path / "blocks_3_6" / "fixed.parquet"]
    assert trial_files(tmp_path / "archive" / "dgbench-0.1.0") == [tmp_path / "archive/dgbench-0.1.0/blocks_3_6/fixed.parquet"]
