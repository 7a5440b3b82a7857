"""Refuse loudly (issue 32, item 4): a sandboxed run missing a required mechanism is refused unless
``--allow-unconfined`` names it; what a run had is printed, stored in run.json and in its score
row, and LEADERBOARD.md marks a run not fully confined. And the run lock comes before any of the
agent's code (item 5)."""

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

import dgbench.runner as runner
from dgbench.cli import main
from dgbench.confinement import REQUIRED, Sandbox, UnconfinedError, check, names, parse_allowed
from dgbench.plugins import prepare_agent
from dgbench.results.leaderboard import leaderboard_markdown
from dgbench.results.score import score
from dgbench.results.store import ResultStore, RunMeta, read_run_meta
from dgbench.runner import RunSpec, run

SETUP = "blocks_3_6"
FIXED = ["--agent", "fixed", "--param", "look_ahead=2", "--param", "time_budget=0.2"]
LABEL = "fixed_look_ahead=2_time_budget=0.2"
REPO = Path(__file__).resolve().parent.parent
# What confine.py of dgbench 0.3 reports on this kind of machine (Landlock ABI 7, as root).
TODAY = ["own session; dies with its parent", "address space <= 4 GiB, <= 3600 CPU s per process (rlimits)",
         "no capabilities", "writes only beneath /tmp/x (Landlock ABI 7); no TCP; no signals, ptrace or abstract "
         "sockets beyond its own processes"]


def fake_process(enforced, skipped):
    """An AgentProcess stand-in for the driver's probe, reporting what it is given."""

    class Fake:
        started = 0

        def __init__(self, spec, limits):
            Fake.started += 1
            self.enforced, self.skipped, self.reasons = list(enforced), list(skipped), {}

        def close(self):
            pass

    return Fake


ALL_BUT_NET = [m for m in REQUIRED if m != "landlock:tcp"]
NO_NET = fake_process(ALL_BUT_NET, ["landlock:tcp: Landlock ABI 3 has no network rules"])


class Fabricated:
    """An executor whose trials are error rows made on the spot (no simulator), each reporting
    ``sandbox`` as a worker's agent process would."""

    workers = 1

    def __init__(self, sandbox):
        self.sandbox = sandbox

    def run(self, spec, trial_ids):
        for k in trial_ids:
            out = runner._error_row(spec, k, k + 1, "fabricated")
            yield runner.TrialOutput(k, out.row, [], self.sandbox if not callable(self.sandbox) else self.sandbox(k))


def spec(process="sandbox"):
    return RunSpec(SETUP, prepare_agent("fixed", {"look_ahead": 2, "time_budget": 0.2}, check=False), agent_process=process)


# ---------------------------------------------------------------- names and the rule


def test_todays_confine_texts_read_as_mechanism_names_and_a_missing_one_is_not_confined():
    assert names(TODAY) == ["session", "rlimits", "capabilities", "landlock:fs", "landlock:tcp", "landlock:scope"]
    today = Sandbox.of(TODAY, [])
    assert "no_new_privs" in today.enforced  # 0.3 said only when it failed
    assert today.confined is False and "namespace:pid" in today.skipped and "cgroup:memory" in today.missing
    assert "landlock:tcp" not in Sandbox.of(TODAY[:3] + ["writes only beneath /tmp/x (Landlock ABI 3)"], []).enforced
    assert set(Sandbox.of(TODAY[:3], ["Landlock unavailable (ENOSYS): writes are not restricted"]).skipped) >= {
        "landlock:fs", "landlock:tcp", "landlock:scope"}
    reported = Sandbox.of(["landlock:fs"], ["cgroup:memory"], {"cgroup:memory": "no memory controller"})
    assert "cgroup:memory: no memory controller" in reported.line()  # box's reasons, where the process has them
    assert Sandbox.of(REQUIRED, []).confined is True
    assert Sandbox.of(REQUIRED, ["cgroup:memory: no memory controller"]).confined is False  # skipped beats enforced
    detailed = [m if m != "cgroup:memory" else "cgroup:memory 4 GiB for the whole tree" for m in REQUIRED]
    assert Sandbox.of(detailed, []).confined is True  # a name, then detail


def test_the_refusal_names_what_is_missing_and_the_flag_and_the_flag_must_name_known_mechanisms():
    sandbox = Sandbox.of(ALL_BUT_NET, ["landlock:tcp: Landlock ABI 3 has no network rules"])
    with pytest.raises(UnconfinedError) as e:
        check(sandbox, parse_allowed("cgroup:memory"))
    assert "landlock:tcp" in str(e.value) and "--allow-unconfined landlock:tcp" in str(e.value)
    assert "ABI 3 has no network rules" in str(e.value)  # why, as reported
    check(sandbox, parse_allowed("landlock:tcp,cgroup:memory"))
    check(sandbox, parse_allowed("all"))
    check(Sandbox.in_process(), frozenset())  # --agent-process none is its own explicit choice
    with pytest.raises(ValueError, match="unknown mechanism.*landlock:udp"):
        parse_allowed("landlock:udp")


def test_a_resumed_run_is_confined_only_if_every_stretch_was():
    full, loose = Sandbox.of(REQUIRED, []), Sandbox.of(ALL_BUT_NET, [])
    assert full.merged(full) == full
    assert full.merged(loose).confined is False and "landlock:tcp" in full.merged(loose).skipped
    assert Sandbox.unknown().merged(full).confined is None  # part of it recorded nothing
    assert Sandbox.unknown().merged(full).enforced == full.enforced
    assert Sandbox.unknown().merged(Sandbox.in_process()).confined is False


# ---------------------------------------------------------------- dgbench run


def test_dgbench_run_refuses_a_sandbox_missing_a_mechanism_and_says_what_and_how(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "AgentProcess", NO_NET)
    out = CliRunner().invoke(main, ["run", *FIXED, "--setup", SETUP, "--trials", "1", "--workers", "1",
                                    "--out", str(tmp_path)])
    assert out.exit_code == 2, out.output
    text = " ".join(out.output.split())
    assert "sandbox: enforced" in text and "skipped landlock:tcp" in text  # the start-up line
    assert "could not apply landlock:tcp" in text and "--allow-unconfined landlock:tcp" in text
    assert not (tmp_path / SETUP / f"{LABEL}.parquet").exists() and not (tmp_path / SETUP / f"{LABEL}.run.json").exists()
    out = CliRunner().invoke(main, ["run", *FIXED, "--setup", SETUP, "--trials", "1", "--allow-unconfined", "landlock:udp",
                                    "--out", str(tmp_path)])
    assert out.exit_code == 2 and "unknown mechanism" in out.output, out.output


def test_a_run_given_the_flag_is_recorded_not_confined_in_run_json_scores_and_leaderboard(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "AgentProcess", NO_NET)
    seen = []
    run(spec(), 2, str(tmp_path), Fabricated(Sandbox.of(ALL_BUT_NET, [])), allow_unconfined={"landlock:tcp"},
        on_sandbox=seen.append)
    assert [s.skipped for s in seen] == [("landlock:tcp",)]
    meta = read_run_meta(tmp_path / SETUP / f"{LABEL}.parquet")
    assert meta.confined is False and meta.confinement_skipped == ["landlock:tcp"]
    assert "namespace:pid" in meta.confinement_enforced
    row = score(tmp_path, write=False).to_pylist()[0]
    assert row["confined"] is False and row["confinement_skipped"] == "landlock:tcp"
    board = leaderboard_markdown(score(tmp_path, write=False))
    assert "‡<br>n = 2" in board and "‡ Not fully confined" in board
    assert f"- `{SETUP}/{LABEL}`: without `landlock:tcp`" in board and "Confinement:" not in board


def test_a_fully_confined_run_is_recorded_so_and_carries_no_mark(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "AgentProcess", fake_process(REQUIRED, []))
    run(spec(), 1, str(tmp_path), Fabricated(Sandbox.of(REQUIRED, [])), allow_unconfined=frozenset())
    meta = read_run_meta(tmp_path / SETUP / f"{LABEL}.parquet")
    assert meta.confined is True and meta.confinement_skipped == [] and meta.confinement_enforced == list(REQUIRED)
    board = leaderboard_markdown(score(tmp_path, write=False))
    assert "‡" not in board and "Confinement:" not in board


def test_a_worker_less_confined_than_the_probe_stops_the_run_and_is_recorded(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "AgentProcess", fake_process(REQUIRED, []))
    worse = Sandbox.of(ALL_BUT_NET, [])
    with pytest.raises(UnconfinedError, match="a worker's agent process.*landlock:tcp"):
        run(spec(), 3, str(tmp_path), Fabricated(lambda k: worse if k == 1 else Sandbox.of(REQUIRED, [])),
            allow_unconfined=frozenset())
    store = ResultStore(tmp_path, SETUP, LABEL)
    assert sorted(store.done_ids()) == [0, 1]  # the trial it ran is kept...
    assert store.read_meta().confined is False  # ...and the run says so


def test_a_library_run_records_what_its_workers_report_without_a_probe(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "AgentProcess", None)  # no probe: run() was not asked to refuse
    run(spec(), 1, str(tmp_path), Fabricated(Sandbox.of(ALL_BUT_NET, [])))
    assert read_run_meta(tmp_path / SETUP / f"{LABEL}.parquet").confinement_skipped == ["landlock:tcp"]


def test_an_in_process_run_is_recorded_not_confined(tmp_path):
    run(spec("none"), 1, str(tmp_path), Fabricated(None), allow_unconfined=frozenset())
    meta = read_run_meta(tmp_path / SETUP / f"{LABEL}.parquet")
    assert meta.confined is False and meta.confinement_skipped == ["sandbox"]
    assert "in-process, no sandbox" in leaderboard_markdown(score(tmp_path, write=False))


def test_the_workers_report_their_agent_process_and_the_rows_stay_as_they_were(tmp_path):
    """A real sandboxed trial: its output carries what its worker's agent process reported, and
    the trial row has exactly the columns it had."""
    from dgbench.results.store import TRIAL_SCHEMA, read_trials

    s = spec()
    got = list(runner.LocalPool(1).run(s, [0]))
    assert got[0].sandbox is not None and "landlock:fs" in got[0].sandbox.enforced
    run(s, 1, str(tmp_path), Fabricated(got[0].sandbox))
    assert read_trials(tmp_path / SETUP / f"{LABEL}.parquet").schema.names == TRIAL_SCHEMA.names


# ---------------------------------------------------------------- runs that recorded nothing


def test_old_runs_read_as_unknown_and_the_leaderboard_says_so_in_one_note(tmp_path):
    old = {k: v for k, v in json.loads((REPO / "results" / SETUP / "fixed_look_ahead=2_time_budget=1.run.json")
                                       .read_text()).items()}
    assert "confined" not in old  # a committed run, made before dgbench recorded its sandbox
    meta = RunMeta.from_json(json.dumps(old))
    assert meta.confined is None and meta.confinement_enforced is None and Sandbox.of_meta(meta) is None
    (tmp_path / SETUP).mkdir()
    for f in (REPO / "results" / SETUP).glob("fixed_look_ahead=2_time_budget=1.*"):
        shutil.copy(f, tmp_path / SETUP / f.name)
    rows = score(tmp_path, write=False)
    assert rows.column("confined").to_pylist() == [None] and rows.column("confinement_skipped").to_pylist() == [None]
    board = leaderboard_markdown(rows)
    assert "‡" not in board and board.count("Confinement: none of these runs recorded") == 1


def test_the_leaderboard_names_the_runs_that_recorded_nothing_beside_recorded_ones(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "AgentProcess", fake_process(REQUIRED, []))
    run(spec(), 1, str(tmp_path), Fabricated(Sandbox.of(REQUIRED, [])), allow_unconfined=frozenset())
    other = RunSpec(SETUP, prepare_agent("fixed", {"look_ahead": 1, "time_budget": 0.2}, check=False))
    run(other, 1, str(tmp_path), Fabricated(None))  # reports nothing: unknown
    board = leaderboard_markdown(score(tmp_path, write=False))
    assert f"Confinement: `{SETUP}/fixed_look_ahead=1_time_budget=0.2` did not record" in board
    assert LABEL not in board.split("Confinement:")[1]


# ---------------------------------------------------------------- the lock before the agent's code


MARKER_AGENT = '''
from pathlib import Path

Path({marker!r}).write_text("imported")

from dgbench_agents.fixed import FixedAgent


class Marked(FixedAgent):
    name = "marked"
'''


def test_a_second_run_fails_on_the_lock_before_the_agents_code_runs(tmp_path, monkeypatch):
    import dgbench.isolation.host as host

    marker = tmp_path / "imported"
    agent = tmp_path / "marked.py"
    agent.write_text(MARKER_AGENT.format(marker=str(marker)))
    spec_text = f"{agent}:Marked"
    prepared = []
    monkeypatch.setattr(host, "prepare", lambda *a, **k: prepared.append(a) or pytest.fail("prepared under a lock"))
    out_dir = tmp_path / "out"
    for process, params in (("none", {"look_ahead": "2", "time_budget": "1"}), ("sandbox", {"look_ahead": "2"})):
        args = ["run", "--agent", spec_text, "--setup", SETUP, "--trials", "1", "--out", str(out_dir),
                "--agent-process", process] + [x for k, v in params.items() for x in ("--param", f"{k}={v}")]
        with runner.run_lock(out_dir, SETUP, spec_text, params):  # the first run, still running
            out = CliRunner().invoke(main, args)
        assert out.exit_code == 2 and "being written by pid" in out.output, out.output
        assert not marker.exists() and not prepared  # the agent's module was not imported, not even confined
    # An entry-point name: the lock is the runner's own, on the results label.
    with runner._exclusive(ResultStore(out_dir, SETUP, LABEL)):
        out = CliRunner().invoke(main, ["run", *FIXED, "--setup", SETUP, "--trials", "1", "--out", str(out_dir)])
    assert out.exit_code == 2 and f"{LABEL}.parquet: being written by pid" in out.output, out.output
    assert not prepared


def test_the_lock_name_is_the_label_for_a_name_and_a_digest_for_a_file(tmp_path):
    assert runner.lock_name("fixed", {"time_budget": "0.2", "look_ahead": "2.0"}) == LABEL
    a = runner.lock_name(f"{tmp_path}/a.py:A", {"x": "1"})
    assert a.startswith("file~") and a == runner.lock_name(f"{tmp_path}/./a.py:A", {"x": "1.0"})
    assert a != runner.lock_name(f"{tmp_path}/a.py:B", {"x": "1"}) != runner.lock_name(f"{tmp_path}/a.py:A", {})
