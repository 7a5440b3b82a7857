"""The runner: determinism across runs and worker counts, resume after kill -9, plugins."""

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pyarrow as pa
import pytest

from dgbench.plugins import AgentSpec, prepare_agent
from dgbench.results.store import read_iterations, read_trials
from dgbench.runner import LocalPool, RunSpec, WorkerStartError, run

SETUP = "blocks_3_6"
N = 2
REPO = Path(__file__).resolve().parent.parent
FIXED = {"look_ahead": 2.0, "time_budget": 0.2}  # a small budget keeps failed plans short


LABEL = "fixed_look_ahead=2_time_budget=0.2"


def spec(agent="fixed", params=None):
    return RunSpec(SETUP, prepare_agent(agent, FIXED if params is None else params, check=False))


def rows(out_dir, label=LABEL):
    path = Path(out_dir) / SETUP / f"{label}.parquet"
    return read_trials(path).to_pylist(), read_iterations(path).to_pylist()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    run(spec(), N, str(out), LocalPool(1))
    return rows(out)


def test_same_command_twice_and_two_workers_give_identical_rows(reference, tmp_path):
    run(spec(), N, str(tmp_path / "a"), LocalPool(2))
    assert rows(tmp_path / "a") == reference
    run(spec(), N, str(tmp_path / "b"), LocalPool(1))
    assert rows(tmp_path / "b") == reference
    trials, iterations = reference
    assert [t["trial_id"] for t in trials] == list(range(N))
    assert len(iterations) == sum(t["iterations"] for t in trials)


def test_each_stretch_of_a_run_is_in_its_ledger_and_a_pass_with_nothing_to_do_is_not(tmp_path):
    from dgbench.results.store import ResultStore

    run(spec(), 1, str(tmp_path), LocalPool(1))
    run(spec(), 1, str(tmp_path), LocalPool(1))  # nothing left to run
    run(spec(), 2, str(tmp_path), LocalPool(1))  # one more trial: a second stretch
    stretches = ResultStore(tmp_path, SETUP, LABEL).read_stretches()
    assert [s["trials"] for s in stretches] == [1, 1]
    assert all(s["seconds"] > 0 and s["workers"] == 1 and s["executor"] == "LocalPool" for s in stretches)
    assert stretches[0]["end"] <= stretches[1]["start"]


def test_resume_after_kill_loses_and_duplicates_nothing(reference, tmp_path):
    cmd = [sys.executable, "-m", "dgbench.cli", "run", "--agent", "fixed", "--param", "look_ahead=2", "--param", "time_budget=0.2",
           "--setup", SETUP, "--trials", str(N), "--workers", "1", "--out", str(tmp_path)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    parts = tmp_path / SETUP / "fixed_look_ahead=2_time_budget=0.2.parts"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (parts.exists() and any(parts.glob("*.trials.parquet"))):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the runner and its workers, mid-run
    proc.wait()
    assert parts.exists(), "the run should have stored something before it was killed"
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    trials, iterations = rows(tmp_path)
    ref_trials, ref_iterations = reference
    strip = lambda rs: [{k: v for k, v in r.items() if k != "agent"} for r in rs]  # noqa: E731
    assert strip(trials) == strip(ref_trials)
    assert strip(iterations) == strip(ref_iterations)


def test_a_worker_that_cannot_start_stops_the_run_with_its_reason(tmp_path):
    bad = RunSpec(SETUP, AgentSpec("fixed", "fixed", (("look_ahead", 2.0),), "test"))  # no time_budget: cannot be built
    with pytest.raises(WorkerStartError, match="time_budget"):
        run(bad, 2, str(tmp_path), LocalPool(1))


def test_agent_from_a_file_runs_in_workers(tmp_path):
    cwd = os.getcwd()
    os.chdir(REPO)  # the spec's path is relative to where the command runs
    try:
        s = spec("examples/heuristic_agent.py:SlowDownNearObstacles", {"budget": 0.1, "cluttered_budget": 0.2})
        run(s, 1, str(tmp_path), LocalPool(1))
    finally:
        os.chdir(cwd)
    trials, _ = rows(tmp_path, s.agent_label)
    assert len(trials) == 1 and trials[0]["outcome"] != "error", trials


def test_iteration_policies_keep_the_trial_rows_and_only_their_iterations(reference, tmp_path, monkeypatch):
    import dgbench.results.store
    from dgbench.results.store import read_run_meta

    monkeypatch.setattr(dgbench.results.store, "SAMPLE_TRIALS", 1)  # "sample" keeps trial 0 only
    ref_trials, ref_iterations = reference
    for policy, kept in (("sample", {0}), ("none", set())):
        out = tmp_path / policy
        run(replace(spec(), iterations=policy), N, str(out), LocalPool(1))
        trials, iterations = rows(out)
        assert trials == ref_trials
        assert iterations == [r for r in ref_iterations if r["trial_id"] in kept]
        assert read_run_meta(out / SETUP / f"{LABEL}.parquet").iterations == policy
    run(spec(), N + 1, str(tmp_path / "none"), LocalPool(1))  # resumed under another policy
    assert read_run_meta(tmp_path / "none" / SETUP / f"{LABEL}.parquet").iterations == "mixed"
    with pytest.raises(ValueError, match="iterations"):
        replace(spec(), iterations="some")


def test_a_trial_whose_iterations_are_not_stored_reruns_to_the_same_rows(reference, tmp_path):
    import pyarrow.parquet as pq

    from dgbench.rerun import rerun
    from dgbench.results.store import ResultsError

    run(replace(spec(), iterations="none"), N, str(tmp_path), LocalPool(1))
    path = tmp_path / SETUP / f"{LABEL}.parquet"
    out = rerun(path, [1])[0]
    ref_trials, ref_iterations = reference
    assert out.row.to_dict() == ref_trials[1]
    assert [r.to_dict() for r in out.iterations] == [r for r in ref_iterations if r["trial_id"] == 1]
    table = pq.read_table(path)  # a stored row that this code does not reproduce is refused, by column
    times = table.column("episode_time").to_pylist()
    times[1] += 1.0
    pq.write_table(table.set_column(table.schema.get_field_index("episode_time"), "episode_time",
                                    pa.array(times, pa.float64())), path)
    with pytest.raises(ResultsError, match="episode_time"):
        rerun(path, [1])


def test_a_run_resumes_only_the_same_agent_code(reference, tmp_path):
    from dgbench.results.store import read_run_meta

    run(spec(), 1, str(tmp_path), LocalPool(1))
    stored = read_run_meta(tmp_path / SETUP / f"{LABEL}.parquet")
    assert stored.agent_identity == spec().agent.identity and "sha256:" in stored.agent_identity
    impostor = replace(spec(), agent=replace(spec().agent, identity="my_plugin.FixedAgent sha256:000000000000"))
    with pytest.raises(RuntimeError, match="another agent named"):
        run(impostor, N, str(tmp_path), LocalPool(1))
    run(spec(), N, str(tmp_path), LocalPool(64))  # 64 workers asked for one trial left: the pool is capped to 1
    assert rows(tmp_path) == reference


def test_two_runs_cannot_write_one_folder_at_once(tmp_path):
    from dgbench.results.store import ResultStore
    from dgbench.runner import RunLockedError, _exclusive

    store = ResultStore(tmp_path, SETUP, LABEL)
    with _exclusive(store):  # another run holds it
        with pytest.raises(RunLockedError, match=rf"being written by pid {os.getpid()}"):
            run(spec(), 1, str(tmp_path), LocalPool(1))
    assert not (tmp_path / SETUP / f"{LABEL}.parquet").exists()  # nothing was computed meanwhile


KILLER = '''
import os, signal
from pathlib import Path

from dgbench_agents.fixed import FixedAgent


class KillsItsWorkerOnce(FixedAgent):
    """Kills the worker process running its episode (as the OOM killer would), once per marker."""

    def __init__(self, look_ahead: float, time_budget: float, marker: str, times: int = 1):
        super().__init__(look_ahead, time_budget)
        self.marker, self.times = Path(marker), times

    def act(self, obs):
        done = int(self.marker.read_text()) if self.marker.exists() else 0
        if done < self.times:
            tmp = self.marker.with_name(self.marker.name + ".tmp")
            tmp.write_text(str(done + 1))
            os.replace(tmp, self.marker)  # whole or not at all: a rerun's reader never sees it half-written
            os.kill(os.getppid(), signal.SIGKILL)  # the episode runs in a child forked from the worker
            os._exit(1)  # and goes with it: an orphan acting on would race the rerun for the marker
        return super().act(obs)
'''


def test_a_worker_killed_mid_trial_is_replaced_and_its_trial_rerun(reference, tmp_path):
    agent_file = tmp_path / "killer.py"
    agent_file.write_text(KILLER)
    params = {**FIXED, "marker": str(tmp_path / "killed")}
    # In the episode's process (as a crash inside PyBullet would be): a sandboxed agent cannot signal its worker.
    killer = replace(spec(f"{agent_file}:KillsItsWorkerOnce", params), agent_process="none")
    run(killer, N, str(tmp_path / "out"), LocalPool(1))
    trials, iterations = rows(tmp_path / "out", killer.agent_label)
    strip = lambda rs: [{k: v for k, v in r.items() if k != "agent"} for r in rs]  # noqa: E731
    ref_trials, ref_iterations = reference
    assert (tmp_path / "killed").read_text() == "1"
    assert strip(trials) == strip(ref_trials) and strip(iterations) == strip(ref_iterations)


def test_a_trial_that_keeps_killing_its_worker_is_stored_as_an_error(tmp_path):
    agent_file = tmp_path / "killer.py"
    agent_file.write_text(KILLER)
    params = {**FIXED, "marker": str(tmp_path / "killed"), "times": 99}
    killer = replace(spec(f"{agent_file}:KillsItsWorkerOnce", params), agent_process="none")
    run(killer, 1, str(tmp_path / "out"), LocalPool(1, retries=2))  # the default is 3
    trials, _ = rows(tmp_path / "out", killer.agent_label)
    assert [t["outcome"] for t in trials] == ["error"]
    assert "worker process died 3 times" in trials[0]["error"] and "signal 9" in trials[0]["error"]


HANGS = '''
import time

from dgbench_agents.fixed import FixedAgent


class Hangs(FixedAgent):
    def act(self, obs):
        time.sleep(3600)
'''


def test_a_trial_that_hangs_is_killed_at_its_wall_clock_limit(tmp_path):
    agent_file = tmp_path / "hangs.py"
    agent_file.write_text(HANGS)
    hangs = replace(spec(f"{agent_file}:Hangs"), trial_timeout=3.0)
    t0 = time.monotonic()
    run(hangs, 1, str(tmp_path / "out"), LocalPool(1))
    trials, _ = rows(tmp_path / "out", hangs.agent_label)
    assert [t["outcome"] for t in trials] == ["error"] and "3 s wall-clock limit" in trials[0]["error"]
    assert time.monotonic() - t0 < 120


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:  # field 4 of /proc/<pid>/stat: the parent
            out.append(int(stat.parent.name))
    return out


@pytest.mark.slow
def test_workers_killed_twenty_times_over_a_run_lose_and_duplicate_nothing(tmp_path):
    import random
    import threading

    n = 16
    ref = tmp_path / "ref"
    run(spec(), n, str(ref), LocalPool(2))
    cmd = [sys.executable, "-m", "dgbench.cli", "run", "--agent", "fixed", "--param", "look_ahead=2", "--param",
           "time_budget=0.2", "--setup", SETUP, "--trials", str(n), "--workers", "2", "--out", str(tmp_path / "out")]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    kills, rng = [], random.Random(0)

    def killer():
        while len(kills) < 20 and proc.poll() is None:
            time.sleep(rng.uniform(1.5, 4.0))
            workers = _children(proc.pid)
            if workers:
                victim = rng.choice(workers)
                try:
                    os.kill(victim, signal.SIGKILL)
                    kills.append(victim)
                except ProcessLookupError:
                    pass

    t = threading.Thread(target=killer)
    t.start()
    _, err = proc.communicate(timeout=1800)
    t.join()
    assert proc.returncode == 0, err[-2000:]
    trials, iterations = rows(tmp_path / "out")
    ref_trials, ref_iterations = rows(ref)
    assert len(kills) >= 10, kills  # the run lasted long enough to be hit many times
    assert [r["trial_id"] for r in trials] == list(range(n))
    ok = [r for r in trials if r["outcome"] != "error"]
    assert ok == [r for r in ref_trials if r["trial_id"] in {o["trial_id"] for o in ok}]  # reruns: the same rows
    given_up = [r for r in trials if r["outcome"] == "error"]  # only a trial whose worker was killed 4 times
    assert all("worker process died 4 times" in r["error"] for r in given_up) and len(given_up) <= 2, given_up


def test_a_shorter_rerun_leaves_the_stored_run_as_it_was(reference, tmp_path):
    from dgbench.results.store import read_run_meta

    run(spec(), N, str(tmp_path), LocalPool(1))
    path = tmp_path / SETUP / f"{LABEL}.parquet"
    before = path.read_bytes(), (tmp_path / SETUP / f"{LABEL}.iterations.parquet").read_bytes()
    run(spec(), 1, str(tmp_path), LocalPool(1))  # every trial asked for is stored: nothing to do
    assert (path.read_bytes(), (tmp_path / SETUP / f"{LABEL}.iterations.parquet").read_bytes()) == before
    assert read_run_meta(path).n_trials == N
