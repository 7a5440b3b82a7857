"""Tuning: the tuned files (writer, validator, the agents' reader), the grid through the runner, BO with SMAC3."""

import dataclasses
import json
import math
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from dgbench import __version__
from dgbench.api import AgentError, MetaParams
from dgbench.api import tuned as tf
from dgbench.plugins import make_agent, prepare_agent
from dgbench.results.leaderboard import tuned_lines
from dgbench.scenario.format import Scenario, save
from dgbench.scenario.suites import load_setup
from dgbench.tuning import tuned_file as tw
from dgbench.tuning.grid import (
    HEATMAPS,
    GridSpec,
    PairScore,
    best,
    fine_values,
    grid_values,
    neighbour_tests,
    run_grid,
    scores_table,
    shown_path,
)
from dgbench.tuning.grid import command as grid_command
from dgbench.tuning.grid import protocol as grid_protocol
from dgbench_agents.bo import BOAgent
from dgbench_agents.grid_search import GridSearchAgent

SETUP = "blocks_3_6"
QUICK_TRIAL = 1  # of the frozen blocks_3_6 suite: ends within a few simulated seconds for the pairs below


def record(method="grid_search", look_ahead=2.0, time_budget=1.0, version=__version__, trials=2000, values=8):
    protocol = tf.Protocol(trials=trials, values=values) if method == "grid_search" else tf.Protocol(trials=trials, iterations=300, seed=0, initial_design=20)
    return tf.Tuned(method, SETUP, look_ahead, time_budget, tf.Objective(0.7, 0.68, 0.72, trials, 12.0, 9.0), protocol,
                    f"suite-x.cost-y.dgbench-{version}", version, "virtual", "dgbench tune grid", summary="s.parquet")


# ---------------------------------------------------------------- tuned files


def test_tuned_file_round_trip_and_the_agents_read_the_same_pair(tmp_path):
    path = tw.write(record(look_ahead=2.286, time_budget=1.5), tmp_path / "grid_search.json")
    back = tf.read(path, "grid_search")
    assert dataclasses.replace(back, date="") == dataclasses.replace(record(look_ahead=2.286, time_budget=1.5), date="")
    assert (back.time_budget, back.protocol, back.objective.value) == (1.5, tf.Protocol(2000, 8), 0.7)
    assert not back.reduced and "paper protocol" in tf.protocol_text("grid_search", back.protocol)
    assert tf.tuned_pair("grid_search", str(path)).look_ahead == 2.286
    agent = GridSearchAgent(tuned=str(path))
    assert agent.act(None) == MetaParams(2.286, 1.5)
    bo = tw.write(record("bo", 0.82, 0.78, trials=50), tmp_path / "bo.json")
    assert tf.read(bo).reduced and BOAgent(tuned=str(bo)).act(None) == MetaParams(0.82, 0.78)
    raw = json.loads(bo.read_text())
    assert raw["protocol"]["reduced"] and raw["protocol"]["paper"] == {"iterations": 300, "trials_per_evaluation": 1000}


def test_grid_search_agent_without_its_file_fails_naming_the_file_and_the_command(tmp_path):
    missing = tmp_path / "nowhere" / "grid_search.json"
    with pytest.raises(AgentError, match=r"nowhere/grid_search.json does not exist.*dgbench tune grid.*--param tuned="):
        make_agent("grid_search", {"tuned": str(missing)})
    with pytest.raises(AgentError, match=r"bo.json does not exist.*dgbench tune bo"):
        make_agent("bo", {"tuned": str(tmp_path / "bo.json")})
    with pytest.raises(tf.TunedFileError, match=r"no such tuned file; make it with `dgbench tune grid"):
        tf.read(missing, "grid_search")


@pytest.mark.parametrize("edit, message", [
    (lambda d: "{not json", "not valid JSON"),
    (lambda d: {**d, "format": "other/9"}, "format 'other/9'"),
    (lambda d: {**d, "method": "bo"}, "holds a bo result"),
    (lambda d: {k: v for k, v in d.items() if k != "pair"}, "missing field 'pair'"),
    (lambda d: {**d, "pair": {"look_ahead": 9.5, "time_budget": 1.0}}, r"'pair.look_ahead' = 9.5"),
    (lambda d: {**d, "pair": {"look_ahead": 2.0, "time_budget": "1"}}, r"'pair.time_budget' = '1'"),
])
def test_malformed_tuned_files_are_refused_naming_the_file_and_field(tmp_path, edit, message):
    path = tmp_path / "grid_search.json"
    good = record().to_dict()
    bad = edit(good)
    path.write_text(bad if isinstance(bad, str) else json.dumps(bad))
    with pytest.raises(ValueError, match=message) as agent_error:
        tf.tuned_pair("grid_search", str(path))
    assert str(path) in str(agent_error.value)
    with pytest.raises(tf.TunedFileError) as full:  # the full validator refuses every one of them too
        tf.read(path, "grid_search")
    assert str(path) in str(full.value)


def test_a_tuned_file_of_another_dgbench_version_is_refused_unless_allowed(tmp_path):
    path = tw.write(record(version="0.0.1"), tmp_path / "grid_search.json")
    with pytest.raises(ValueError, match=r"tuned under dgbench 0.0.1.*this is dgbench .*allow_stale=true"):
        GridSearchAgent(tuned=str(path))
    assert GridSearchAgent(tuned=str(path), allow_stale=True).act(None) == MetaParams(2.0, 1.0)
    # the override is part of the label, so such rows never pass for the tuned baseline
    assert "_allow_stale=true" in prepare_agent("grid_search", {"tuned": str(path), "allow_stale": "true"}).label


def test_a_small_run_does_not_replace_a_bigger_result_without_force(tmp_path):
    path = tw.write(record(trials=2000), tmp_path / "grid_search.json")
    small = tf.Protocol(trials=2, values=2)
    with pytest.raises(tf.TunedFileError, match=r"128,000 trials.*--force"):
        tw.check_replace(path, small)
    tw.check_replace(path, small, force=True)
    tw.check_replace(path, tf.Protocol(trials=3000, values=8))  # a bigger one may


def test_leaderboard_lines_name_the_protocol_and_missing_files(tmp_path):
    grid = tw.write(record(trials=100), tmp_path / "grid_search.json")
    lines = tuned_lines({"grid_search": grid, "bo": tmp_path / "bo.json"})
    text = "\n".join(lines)
    assert "reduced protocol: 8 x 8 values, 100 trials per pair (paper: 8 x 8 values, 2,000 trials per pair)" in text
    assert "`bo`: not tuned yet" in text and "bo.json" in text


# ---------------------------------------------------------------- the grid


def test_grid_values_are_evenly_spaced_and_hold_the_papers_pair():
    looks, budgets = grid_values(8)
    assert looks == (1, 2, 3, 4, 5, 6, 7, 8) and budgets == (0.5, 1, 1.5, 2, 2.5, 3, 3.5, 4)
    assert (2.0, 1.0) in GridSpec(values=8).pairs() and len(GridSpec(values=8).pairs()) == 64
    assert grid_values(2) == ((4, 8), (2, 4))


def test_the_second_stage_halves_the_step_around_the_best_pair_and_reaches_its_neighbours():
    assert fine_values((2.0, 1.0), 8, 5) == ((1, 1.5, 2, 2.5, 3), (0.5, 0.75, 1, 1.25, 1.5))
    assert fine_values((1.0, 0.5), 8, 5) == ((0.5, 1, 1.5, 2), (0.25, 0.5, 0.75, 1))  # inside (0, max]
    assert fine_values((8.0, 4.0), 8, 3) == ((7.5, 8), (3.75, 4))
    spec = GridSpec(values=8, trials=200, centre=(2.0, 1.0))
    assert spec.stem == "grid_fine" and len(spec.pairs()) == 25
    record_ = grid_protocol(spec)
    assert record_.refine_pairs == 16 and record_.evaluations == 64 + 16  # 9 of the 25 are coarse pairs
    assert "then 5 x 5 at half the step" in tf.protocol_text("grid_search", record_)


def test_the_best_pair_is_tested_against_its_neighbours_on_the_same_trials(tmp_path):
    from fake_runs import _trial

    from dgbench.results.store import OUTCOMES, trials_table, write_parquet

    wins = {(4, 2): [1, 1, 1, 1, 0, 1], (8, 2): [0, 0, 1, 0, 0, 1], (4, 4): [1, 1, 1, 0, 1, 1], (8, 4): [0] * 6}
    scores = []
    for (la, tb), ok in wins.items():
        rows = [dataclasses.replace(_trial(k, "x"), success=bool(v), outcome="success" if v else "collision",
                                    grasp_time=5.0 if v else None) for k, v in enumerate(ok)]
        path = tmp_path / f"{la}_{tb}.parquet"
        write_parquet(trials_table(rows), path)
        outcomes = {o: 0 for o in OUTCOMES} | {"success": sum(ok), "collision": 6 - sum(ok)}
        scores.append(dataclasses.replace(score(la, tb, sum(ok) / 6, 5.0), n_trials=6, trials_file=str(path),
                                          outcomes=outcomes))
    table = scores_table(SETUP, scores, best(scores))
    tests = {(r["look_ahead"], r["time_budget"]): r for r in neighbour_tests(table, GridSpec(values=2)).to_pylist()}
    assert set(tests) == {(8, 2), (4, 4), (8, 4)}  # the best pair (4, 2) and ties broken by grasp time
    assert (tests[(8, 2)]["b"], tests[(8, 2)]["c"]) == (3, 0)
    assert (tests[(4, 4)]["b"], tests[(4, 4)]["c"]) == (1, 1) and tests[(4, 4)]["mcnemar_p"] == 1.0
    assert tests[(8, 4)]["b"] == 5 and tests[(8, 4)]["mcnemar_p"] < 0.07


def score(la, tb, rate, gt):
    return PairScore(la, tb, "x", 10, int(rate * 10), rate, 0, 1, gt, None, {}, "v", "virtual", "f")


def test_best_pair_is_the_highest_success_rate_then_the_shortest_grasp_time():
    assert (best([score(1, 1, 0.5, 5.0), score(2, 1, 0.7, 9.0), score(3, 1, 0.6, 1.0)]).look_ahead) == 2
    assert best([score(1, 1, 0.7, 9.0), score(2, 1, 0.7, 8.0), score(3, 1, 0.7, None)]).look_ahead == 2
    assert best([score(2, 2, 0.0, None), score(2, 1, 0.0, None)]).time_budget == 1  # then the smaller budget


@pytest.fixture(scope="module")
def quick_suite(tmp_path_factory):
    """A one-trial blocks_3_6 suite (a real trial, renumbered 0) that every tiny-grid pair ends quickly."""
    suite = load_setup(SETUP)
    trial = dataclasses.replace(suite.trials[QUICK_TRIAL], trial_id=0)
    folder = tmp_path_factory.mktemp("scenarios")
    save(Scenario(SETUP, dict(suite.generator, n_trials=1), (trial,)), folder / f"{SETUP}.json")
    return folder


@pytest.mark.slow  # end to end, minutes of the fast subset's budget: `python -m pytest -m slow`
def test_tiny_grid_writes_parquet_heatmaps_and_a_best_pair_the_agent_reads_and_resumes(quick_suite, tmp_path):
    spec = GridSpec(SETUP, values=2, trials=1, scenarios_dir=str(quick_suite))
    seen = []
    result = run_grid(spec, tmp_path, workers=1, on_progress=seen.append)
    table = pq.read_table(tmp_path / "grid.parquet")
    assert table.num_rows == 4 and sorted(zip(table["look_ahead"].to_pylist(), table["time_budget"].to_pylist())) == [
        (4, 2), (4, 4), (8, 2), (8, 4)]
    assert table["best"].to_pylist().count(True) == 1 and all(n == 1 for n in table["n_trials"].to_pylist())
    assert all(0 <= lo <= r <= hi <= 1 for lo, r, hi in zip(*(table[c].to_pylist() for c in ("ci_low", "success_rate", "ci_high"))))
    for name in HEATMAPS.values():
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert seen[-1].done == seen[-1].total == 4
    # each pair is exactly a `dgbench run --agent fixed` run: same label, stored by the runner
    label = prepare_agent("fixed", {"look_ahead": "4", "time_budget": "2"}).label
    assert (tmp_path / "runs" / SETUP / f"{label}.parquet").exists()
    # the best-pair file, read by the agent
    record_ = tw.tuned_record("grid_search", SETUP, result.best, grid_protocol(spec), spec.clock, grid_command(spec, tmp_path),
                              result.summary_path)
    path = tw.write(record_, tmp_path / "tuned" / "grid_search.json")
    record_ = tf.read(path, "grid_search")
    assert record_.reduced and record_.protocol == tf.Protocol(trials=1, values=2)
    assert record_.benchmark_version.endswith(f"dgbench-{__version__}") and "--values 2 --trials 1" in record_.command
    assert GridSearchAgent(tuned=str(path)).act(None) == MetaParams(result.best.look_ahead, result.best.time_budget)
    # a second run finds everything stored and gives the same table
    again = []
    run_grid(spec, tmp_path, workers=1, on_progress=again.append)
    assert all(p.pair_done == 1 for p in again) and again[0].done == 4
    assert pq.read_table(tmp_path / "grid.parquet").drop(["trials_file"]).equals(table.drop(["trials_file"]))


# ---------------------------------------------------------------- BO


@pytest.mark.slow  # end to end, minutes of the fast subset's budget: `python -m pytest -m slow`
def test_bo_runs_resumes_by_replay_and_extends(quick_suite, tmp_path):
    from dgbench.tuning.bo import HISTORY_FILE, BOSpec, HistoryError, run_bo
    from dgbench.tuning.bo import command as bo_command
    from dgbench.tuning.bo import protocol as bo_protocol

    spec = BOSpec(SETUP, iterations=2, trials=1, seed=3, initial=1, scenarios_dir=str(quick_suite))
    first = run_bo(spec, tmp_path, workers=1)
    history = pq.read_table(tmp_path / HISTORY_FILE).to_pylist()
    assert [r["iteration"] for r in history] == [0, 1]
    assert all(0 <= r["look_ahead"] <= 8 and 0 <= r["time_budget"] <= 4 for r in history)
    assert all(math.isclose(r["cost"], 1 - r["success_rate"]) for r in history)
    assert history[0]["origin"].startswith("Initial Design")
    assert all(r["look_ahead"] == round(r["proposed_look_ahead"], 3) for r in history)
    # extending replays the two stored evaluations (SMAC proposes them again) and adds one
    seen = []
    longer = run_bo(dataclasses.replace(spec, iterations=3), tmp_path, workers=1, on_progress=seen.append)
    rows = pq.read_table(tmp_path / HISTORY_FILE).to_pylist()
    assert len(rows) == 3 and rows[:2] == history and {p.replayed for p in seen} == {2}
    assert longer.best.success_rate >= first.best.success_rate
    assert longer.plot_path == tmp_path / "bo_history.png" and longer.plot_path.read_bytes()[:4] == b"\x89PNG"
    spec3 = dataclasses.replace(spec, iterations=3)
    record_ = tw.tuned_record("bo", SETUP, longer.best, bo_protocol(spec3), spec.clock, bo_command(spec3, tmp_path),
                              longer.history_path)
    path = tw.write(record_, tmp_path / "bo.json")
    assert BOAgent(tuned=str(path)).act(None) == MetaParams(longer.best.look_ahead, longer.best.time_budget)
    assert tf.read(path).protocol == tf.Protocol(trials=1, iterations=3, seed=3, initial_design=1)
    with pytest.raises(HistoryError, match=r"seed = 3.*--seed 3"):
        run_bo(dataclasses.replace(spec, seed=4), tmp_path, workers=1)


def test_recorded_paths_are_relative_to_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert shown_path(tmp_path / "results" / "grid.parquet") == str(Path("results") / "grid.parquet")
    assert shown_path("/elsewhere/grid.parquet") == "/elsewhere/grid.parquet"


@pytest.mark.slow  # end to end, minutes of the fast subset's budget: `python -m pytest -m slow`
def test_smac_proposals_do_not_depend_on_this_processs_hash_seed(tmp_path):
    """SMAC's search iterates over sets: its proposals changed with PYTHONHASHSEED until it ran
    in a child interpreter with a fixed one. Two parents with different hash seeds must agree."""
    import subprocess
    import sys

    script = (
        "import sys; from pathlib import Path\n"
        "from dgbench.tuning.bo import BOSpec, SmacProcess\n"
        "with SmacProcess(BOSpec(iterations=12, trials=1, seed=5, initial=3), Path(sys.argv[1])) as s:\n"
        "    out = []\n"
        "    for _ in range(6):\n"
        "        la, tb, *_ = s.ask(); out.append((la, tb)); s.tell(abs(la - 1.0) / 8 + abs(tb - 0.5) / 4)\n"
        "print(out)\n"
    )
    runs = []
    for seed in ("1", "2"):
        env = dict(__import__("os").environ, PYTHONHASHSEED=seed)
        done = subprocess.run([sys.executable, "-c", script, str(tmp_path / seed)], env=env, capture_output=True,
                              text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        runs.append(done.stdout.strip().splitlines()[-1])
    assert runs[0] == runs[1]
