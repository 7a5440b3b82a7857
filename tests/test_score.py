"""Scoring: intervals and tests against known values, version refusal, incomplete runs, LEADERBOARD."""

import math

import numpy as np
import pyarrow.parquet as pq
import pytest
from rich.console import Console
from scipy.stats import binomtest

from dgbench.results.leaderboard import PAPER_HEADING, leaderboard_markdown, load_paper_table
from dgbench.results.score import (
    SCORE_SCHEMA,
    VersionMismatchError,
    excluded_files,
    mcnemar_exact,
    newcombe_paired_interval,
    paired,
    render_paired,
    render_scores,
    score,
    wilson_interval,
)
from dgbench.results.store import ResultsError, ResultStore, RunMeta, TrialRow, trials_table


def trial(tid, outcome, agent, setup="blocks_3_6", version="v1", grasp=None):
    ok = outcome == "success"
    return TrialRow(
        setup=setup, trial_id=tid, agent=agent, benchmark_version=version, clock="virtual", outcome=outcome,
        success=ok, grasp_time=(grasp if grasp is not None else 5.0 + tid % 7) if ok else None,
        episode_time=30.0, iterations=4, t_agent=0.0, t_prediction=0.0, t_ik=0.0, t_grasp_planning=0.0,
        t_motion_planning=0.0, collision_checks=0, clipped_actions=0,
        error="crash" if outcome == "error" else None, seed=tid,
    )


def write_run(root, agent, outcomes, setup="blocks_3_6", version="v1", n_expected=None, ids=None, grasp=None):
    ids = list(range(len(outcomes))) if ids is None else ids
    m = RunMeta(setup=setup, agent=agent, benchmark_version=version, clock="virtual", agent_spec=agent,
                n_trials=len(outcomes) if n_expected is None else n_expected)
    store = ResultStore(root, setup, agent, m)
    store.write_meta()
    store.append([trial(i, o, agent, setup, version, grasp) for i, o in zip(ids, outcomes)])
    store.consolidate()
    return store


# ---------------------------------------------------------------- statistics


@pytest.mark.parametrize("k,n,lo,hi", [
    (0, 10, 0.0, 0.2775328),  # closed-form Wilson 95 % values, z = 1.959964 (also checked against scipy)
    (10, 10, 0.7224672, 1.0),
    (50, 100, 0.4038315, 0.5961685),
    (1, 10, 0.0178762, 0.4041500),
])
def test_wilson_against_reference(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-6)
    ref = binomtest(k, n).proportion_ci(method="wilson")
    assert got == pytest.approx((ref.low, ref.high), abs=1e-12)
    assert all(math.isnan(x) for x in wilson_interval(0, 0))


def test_mcnemar_exact_by_hand():
    # b = 1, c = 6: P = 2 * (C(7,0) + C(7,1)) / 2**7 = 16 / 128
    assert mcnemar_exact(1, 6) == pytest.approx(0.125)
    assert mcnemar_exact(6, 1) == pytest.approx(0.125)
    assert mcnemar_exact(0, 5) == pytest.approx(2 / 32)
    assert mcnemar_exact(3, 3) == pytest.approx(1.0)
    assert mcnemar_exact(0, 0) == 1.0
    # b = 2, c = 10: 2 * sum_{i<=2} C(12, i) / 2**12 = 2 * 79 / 4096
    assert mcnemar_exact(2, 10) == pytest.approx(158 / 4096)


def test_newcombe_paired_interval():
    # With a*d - b*c in [0, n/2] the corrected correlation is 0 and the interval is the
    # square-and-add of the two marginal Wilson intervals.
    a, b, c, d = 5, 5, 5, 5
    n = 20
    l1, u1 = wilson_interval(a + b, n)
    l2, u2 = wilson_interval(a + c, n)
    assert newcombe_paired_interval(a, b, c, d) == pytest.approx(
        (-math.hypot(0.5 - l1, u2 - 0.5), math.hypot(u1 - 0.5, 0.5 - l2)))
    for cells in [(40, 12, 3, 45), (0, 0, 0, 10), (10, 0, 0, 0), (0, 7, 0, 0), (30, 2, 9, 1)]:
        lo, hi = newcombe_paired_interval(*cells)
        a, b, c, d = cells
        diff = (b - c) / sum(cells)
        assert -1 <= lo <= diff <= hi <= 1
        assert newcombe_paired_interval(a, c, b, d) == pytest.approx((-hi, -lo))  # mirror
    # Large n: close to the Wald interval on the discordant pairs.
    a, b, c, d = 4000, 600, 400, 5000
    n = a + b + c + d
    diff = (b - c) / n
    se = math.sqrt((b + c) - (b - c) ** 2 / n) / n
    assert newcombe_paired_interval(a, b, c, d) == pytest.approx((diff - 1.96 * se, diff + 1.96 * se), abs=5e-4)


# ---------------------------------------------------------------- scores


def test_score_columns(tmp_path):
    outcomes = ["success"] * 6 + ["collision", "knocked_over", "end_of_trajectory", "error"]
    write_run(tmp_path, "mc_tl", outcomes)
    write_run(tmp_path, "random", ["success", "timeout"] * 5)
    table = score(tmp_path)
    assert table.schema.equals(SCORE_SCHEMA)
    assert "successful trials only" in SCORE_SCHEMA.field("grasp_time_mean").metadata[b"doc"].decode()
    assert pq.read_table(tmp_path / "scores.parquet").num_rows == 2
    rows = {r["agent"]: r for r in table.to_pylist()}
    assert table.column("agent").to_pylist() == ["random", "mc_tl"]  # the paper's order
    r = rows["mc_tl"]
    assert (r["n_trials"], r["n_expected"], r["complete"]) == (10, 10, True)
    assert r["success_rate"] == 0.6
    assert (r["ci_low"], r["ci_high"]) == pytest.approx(wilson_interval(6, 10))
    times = np.array([5.0 + i % 7 for i in range(6)])  # successes only
    assert r["grasp_time_mean"] == pytest.approx(times.mean())
    assert r["grasp_time_std"] == pytest.approx(times.std(ddof=1))
    assert (r["n_success"], r["n_collision"], r["n_knocked_over"], r["n_end_of_trajectory"], r["n_timeout"],
            r["n_error"]) == (6, 1, 1, 1, 0, 1)
    assert (r["benchmark_version"], r["clock"]) == ("v1", "virtual")
    assert rows["random"]["n_timeout"] == 5


def test_incomplete_runs_are_marked(tmp_path):
    write_run(tmp_path, "bo", ["success", "collision"] * 3, n_expected=2000)
    (r,) = score(tmp_path).to_pylist()
    assert (r["n_trials"], r["n_expected"], r["complete"]) == (6, 2000, False)
    text = leaderboard_markdown(score(tmp_path, write=False))
    assert "† Incomplete" in text and "`blocks_3_6/bo`: 6 of 2000 trials" in text
    assert "0.500 [" in text and "] †" in text
    assert "] †<br>n = 6 |" in text


def test_missing_run_json_is_incomplete(tmp_path):
    store = write_run(tmp_path, "bo", ["success"] * 3)
    store.run_path.unlink()
    (r,) = score(store.trials_path, write=False).to_pylist()  # the file named: scored, without its run record
    assert r["n_expected"] is None and r["complete"] is False
    assert score(tmp_path).num_rows == 0  # in a folder, a file without its run record is no run


def test_a_folders_runs_are_the_files_whose_run_record_names_their_setup(tmp_path):
    write_run(tmp_path, "bo", ["success"] * 3)
    other = write_run(tmp_path / "probes", "random", ["success"] * 2)  # probes/blocks_3_6/random: too deep
    stray = tmp_path / "probes" / "random.parquet"  # beside a run record that names blocks_3_6, not "probes"
    stray.write_bytes(other.trials_path.read_bytes())
    stray.with_name("random.run.json").write_bytes(other.run_path.read_bytes())
    assert [(r["setup"], r["agent"]) for r in score(tmp_path).to_pylist()] == [("blocks_3_6", "bo")]


def test_mixed_versions_are_refused_naming_files(tmp_path):
    a = write_run(tmp_path, "mc_tl", ["success"] * 3, version="v1")
    b = write_run(tmp_path, "random", ["collision"] * 3, version="v2")
    write_run(tmp_path, "bo", ["success"] * 3, setup="household", version="v9")  # other setup: fine
    with pytest.raises(VersionMismatchError) as e:
        score(tmp_path)
    assert str(a.trials_path) in str(e.value) and str(b.trials_path) in str(e.value)
    assert "blocks_3_6" in str(e.value)
    with pytest.raises(VersionMismatchError):
        paired(tmp_path, "random")
    assert not (tmp_path / "scores.parquet").exists()


def test_mismatched_versions_can_be_excluded(tmp_path):
    write_run(tmp_path, "mc_tl", ["success"] * 3, version="v1")
    write_run(tmp_path, "bo", ["success"] * 3, version="v1")
    odd = write_run(tmp_path, "random", ["collision"] * 3, version="v2")
    table = score(tmp_path, exclude_mismatched=True)
    assert sorted(table.column("agent").to_pylist()) == ["bo", "mc_tl"]
    assert excluded_files(table) == [str(odd.trials_path)]
    assert excluded_files(pq.read_table(tmp_path / "scores.parquet")) == [str(odd.trials_path)]
    assert str(odd.trials_path) in leaderboard_markdown(table)


def test_a_file_mixing_versions_is_refused(tmp_path):
    path = tmp_path / "blocks_3_6" / "bo.parquet"
    path.parent.mkdir()
    pq.write_table(trials_table([trial(0, "success", "bo", version="v1"), trial(1, "success", "bo", version="v2")]), path)
    ResultStore(tmp_path, "blocks_3_6", "bo", RunMeta("blocks_3_6", "bo", "v1", "virtual", "bo", 2)).write_meta()
    with pytest.raises(VersionMismatchError, match=r"bo\.parquet: one file mixes benchmark versions: v1, v2"):
        score(tmp_path)


def test_duplicate_trials_in_a_file_are_refused(tmp_path):
    path = tmp_path / "blocks_3_6" / "bo.parquet"
    path.parent.mkdir()
    pq.write_table(trials_table([trial(0, "success", "bo"), trial(0, "success", "bo")]), path)
    ResultStore(tmp_path, "blocks_3_6", "bo", RunMeta("blocks_3_6", "bo", "v1", "virtual", "bo", 2)).write_meta()
    with pytest.raises(ResultsError, match="duplicate trial ids"):
        score(tmp_path)


# ---------------------------------------------------------------- paired


def test_paired_on_common_trials(tmp_path):
    # Common trials 0..9. both succeed on 0-1, only mc_tl on 2-7 (b = 6), only random on 8 (c = 1).
    mc = ["success"] * 8 + ["collision"] * 2 + ["success"] * 5
    rnd = ["success", "success"] + ["collision"] * 6 + ["success", "timeout"]
    write_run(tmp_path, "mc_tl", mc)                 # trials 0..14
    write_run(tmp_path, "random", rnd)                # trials 0..9
    write_run(tmp_path, "bo", ["success"], setup="household")  # no reference in this setup: skipped
    (r,) = paired(tmp_path, "random").to_pylist()
    assert (r["agent"], r["against"], r["n_common"], r["b"], r["c"]) == ("mc_tl", "random", 10, 6, 1)
    assert (r["success_rate"], r["success_rate_against"]) == (0.8, 0.3)
    assert r["difference"] == pytest.approx(0.5)
    assert r["mcnemar_p"] == pytest.approx(0.125)
    assert (r["ci_low"], r["ci_high"]) == pytest.approx(newcombe_paired_interval(2, 6, 1, 1))
    with pytest.raises(ResultsError, match="no results for agent 'nobody'"):
        paired(tmp_path, "nobody")
    # the tables name the two discordant counts in words, beside the test they feed
    text = leaderboard_markdown(score(tmp_path, write=False), paired_table=paired(tmp_path, "random"))
    header = next(ln for ln in text.splitlines() if ln.startswith("| setup | agent | n |"))
    assert header.endswith("| only the agent succeeded | only random succeeded | McNemar p |")
    assert "| `mc_tl` | 10 | 0.800 | 0.300 | +0.500 [" in text and "| 6 | 1 | 0.125 |" in text
    assert "McNemar's exact test" in text and "b:" not in text
    console = Console(record=True, width=250)
    render_paired(console, paired(tmp_path, "random"))
    out = console.export_text()
    assert "only agent succeeded" in out and "only random succeeded" in out and "McNemar p" in out


# ---------------------------------------------------------------- leaderboard and rendering


def _paper_strings(paper):
    for row in paper["rows"]:
        yield f"{row['grasp_time_mean_s']:.2f} ± {row['grasp_time_std_s']:#.4g}"


def test_leaderboard_keeps_paper_numbers_in_the_reference_section(tmp_path):
    write_run(tmp_path, "mc_tl", ["success"] * 7 + ["collision"] * 3, grasp=3.25)
    write_run(tmp_path, "random", ["success"] * 3 + ["collision"] * 7, grasp=4.5)
    write_run(tmp_path, "my_agent", ["success"] * 3, setup="cluttered_household", grasp=2.0)
    paper = load_paper_table()
    text = leaderboard_markdown(score(tmp_path), paper)
    assert text.startswith("<!-- Generated by `dgbench score`") and "do not edit" in text.lower()
    assert "Benchmark version: `v1`" in text
    ours, ref = text.split(PAPER_HEADING)
    assert "reference only, not comparable" in PAPER_HEADING
    for s in _paper_strings(paper):
        assert s not in ours
        assert s in ref
    assert "| MC (T + L) (`mc_tl`) | 0.720 | 12.01 ± 9.975 |" in ref
    assert "Online-reachability" in ref and "16.90 ± 6.953" in ref
    assert "successful trials only" in ours
    lines = [ln for ln in ours.splitlines() if ln.startswith("| `")]
    assert [ln.split("|")[1].strip() for ln in lines] == ["`random`", "`mc_tl`", "`my_agent`"]
    header = next(ln for ln in ours.splitlines() if ln.startswith("| Agent"))
    assert [h in header for h in ("blocks_3_6", "blocks_7_9", "household", "cluttered_household")] == [True] * 4
    assert "0.700 [" in ours and "3.25 ± 0.00" in ours
    assert PAPER_HEADING not in leaderboard_markdown(score(tmp_path, write=False), None)


def test_paper_table_is_package_data():
    paper = load_paper_table()
    assert len(paper["rows"]) == 32
    assert {r["setup"] for r in paper["rows"]} == {"blocks_3_6", "blocks_7_9", "household", "cluttered_household"}


def test_render_tables(tmp_path):
    write_run(tmp_path, "mc_tl", ["success"] * 8 + ["error"] * 2, n_expected=20)
    write_run(tmp_path, "random", ["success"] * 2 + ["collision"] * 8)
    console = Console(record=True, width=200)
    render_scores(console, score(tmp_path, write=False))
    render_paired(console, paired(tmp_path, "random"))
    out = console.export_text()
    assert "mc_tl" in out and "10/20 incomplete" in out and "paired comparison against random" in out


def test_score_draws_the_leaderboard_figure_and_links_it(tmp_path):
    from click.testing import CliRunner

    from dgbench.cli import main

    results = tmp_path / "results"
    write_run(results, "random", ["success", "collision", "success"])
    board = tmp_path / "LEADERBOARD.md"
    out = CliRunner().invoke(main, ["score", "--results", str(results), "--leaderboard", str(board)])
    assert out.exit_code == 0, out.output
    assert (tmp_path / "leaderboard.png").read_bytes()[:4] == b"\x89PNG"
    assert "](leaderboard.png)" in board.read_text()
    out = CliRunner().invoke(main, ["score", "--results", str(results), "--leaderboard", str(board), "--no-plot"])
    assert out.exit_code == 0 and "leaderboard.png" not in board.read_text()


def test_a_run_with_no_trial_yet_is_drawn_without_a_bar(tmp_path):
    from click.testing import CliRunner

    from dgbench.cli import main

    results = tmp_path / "results"
    write_run(results, "random", ["success", "collision"])
    write_run(results, "fixed", [], n_expected=10)  # started, nothing stored yet: no success rate
    board = tmp_path / "LEADERBOARD.md"
    out = CliRunner().invoke(main, ["score", "--results", str(results), "--leaderboard", str(board)])
    assert out.exit_code == 0, out.output
    assert (tmp_path / "leaderboard.png").read_bytes()[:4] == b"\x89PNG" and "fixed" in board.read_text()


def test_the_leaderboard_goes_beside_the_results_it_scores(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from dgbench.cli import main

    monkeypatch.chdir(tmp_path)  # the repository's own LEADERBOARD.md would be ./LEADERBOARD.md
    other = tmp_path / "mine"
    write_run(other, "random", ["success", "collision"])
    out = CliRunner().invoke(main, ["score", "--results", str(other), "--no-plot"])
    assert out.exit_code == 0, out.output
    assert (other / "LEADERBOARD.md").exists() and not (tmp_path / "LEADERBOARD.md").exists()
    results = tmp_path / "results"
    write_run(results, "random", ["success"])
    out = CliRunner().invoke(main, ["score", "--results", str(results), "--no-plot"])
    assert out.exit_code == 0 and (tmp_path / "LEADERBOARD.md").exists()  # results/ scores into the folder above


def test_trials_still_in_parts_are_scored_as_stored(tmp_path):
    from fake_runs import _trial

    from dgbench.results.score import score as score_runs
    from dgbench.results.store import ResultStore, RunMeta

    def store(agent):
        s = ResultStore(tmp_path, "blocks_3_6", agent, RunMeta("blocks_3_6", agent, "v1", "virtual", agent, 5))
        s.write_meta()
        return s

    interrupted = store("random")  # Ctrl-C before the first consolidation: parts only
    interrupted.append([_trial(0, "random"), _trial(1, "random")])
    resumed = store("fixed")  # consolidated once, then more parts
    resumed.append([_trial(0, "fixed")])
    resumed.consolidate()
    resumed.append([_trial(1, "fixed"), _trial(2, "fixed")])
    rows = {r["agent"]: r for r in score_runs(tmp_path, write=False).to_pylist()}
    assert (rows["random"]["n_trials"], rows["random"]["complete"]) == (2, False)
    assert (rows["fixed"]["n_trials"], rows["fixed"]["n_expected"]) == (3, 5)


@pytest.mark.parametrize("change, message", [
    ({"trial_id": 2000}, "not a trial of blocks_3_6's suite"),
    ({"grasp_time": -1.0}, "outside the episode"),
    ({"grasp_time": 31.0}, "outside the episode"),  # after the 30 s episode ended
])
def test_rows_a_run_cannot_have_produced_are_refused(tmp_path, change, message):
    import dataclasses

    from fake_runs import _trial

    from dgbench.results.score import score as score_runs

    s = ResultStore(tmp_path, "blocks_3_6", "x", RunMeta("blocks_3_6", "x", "v1", "virtual", "x", 1))
    s.write_meta()
    s.append([dataclasses.replace(_trial(0, "x"), **change)])
    s.consolidate()
    with pytest.raises(ResultsError, match=message):
        score_runs(tmp_path, write=False)


def test_the_leaderboard_carries_the_paired_comparisons_when_asked(tmp_path):
    from click.testing import CliRunner

    from dgbench.cli import main

    results = tmp_path / "results"
    write_run(results, "grid_search", ["success", "collision", "success", "collision"])
    write_run(results, "random", ["collision", "collision", "success", "success"])
    board = tmp_path / "LEADERBOARD.md"
    out = CliRunner().invoke(main, ["score", "--results", str(results), "--leaderboard", str(board), "--no-plot",
                                    "--against", "grid_search"])
    assert out.exit_code == 0, out.output
    text = board.read_text()
    assert "## Paired comparisons against `grid_search`" in text and "| `random` | 4 |" in text


def test_the_leaderboard_says_which_suite_each_setup_was_scored_on():
    from dgbench.results.score import _frozen_checksum, _suite_text

    frozen = _frozen_checksum("blocks_3_6")
    assert "the frozen public suite" in _suite_text("blocks_3_6", [f"suite-{frozen}.cost-x.dgbench-0.3.0"])
    assert "another suite" in _suite_text("blocks_3_6", ["suite-0123456789ab.cost-x.dgbench-0.3.0"])
    assert _suite_text("blocks_3_6", ["v1"]) == ""


def test_a_corrupted_part_gets_one_line_naming_it_from_run_and_score(tmp_path):
    from click.testing import CliRunner
    from fake_runs import _trial

    from dgbench.cli import main
    from dgbench.plugins import prepare_agent
    from dgbench.results.store import ResultStore, RunMeta
    from dgbench.runner import RunSpec, resolved

    version = resolved(RunSpec("blocks_3_6", prepare_agent("random"))).benchmark_version
    s = ResultStore(tmp_path, "blocks_3_6", "random", RunMeta("blocks_3_6", "random", version, "virtual", "random", 5))
    s.write_meta()
    s.append([_trial(0, "random")])
    part = next(s.parts_dir.glob("*.trials.parquet"))
    part.write_bytes(part.read_bytes()[:40])  # a torn or damaged file
    out = CliRunner().invoke(main, ["score", "--results", str(tmp_path), "--no-plot"])
    assert out.exit_code != 0 and part.name in out.output and "Traceback" not in out.output, out.output
    out = CliRunner().invoke(main, ["run", "--agent", "random", "--setup", "blocks_3_6", "--trials", "1", "--out", str(tmp_path),
                                    "--agent-process", "none"])
    assert out.exit_code != 0 and part.name in out.output and "Move that file away" in out.output, out.output
    assert out.exception is None or isinstance(out.exception, SystemExit), out.exception


def test_a_hidden_suite_is_made_run_and_named_on_the_leaderboard(tmp_path):
    from click.testing import CliRunner

    from dgbench.cli import main

    hidden, results = tmp_path / "hidden", tmp_path / "scores"
    r = CliRunner()
    out = r.invoke(main, ["make-scenarios", "--setup", "blocks_3_6", "--seed", "12345", "--trials", "2", "--out", str(hidden)])
    assert out.exit_code == 0, out.output
    out = r.invoke(main, ["run", "--agent", "random", "--setup", "blocks_3_6", "--scenarios", str(hidden), "--trials", "2",
                          "--workers", "1", "--out", str(results)])
    assert out.exit_code == 0, out.output
    out = r.invoke(main, ["score", "--results", str(results), "--no-plot"])
    assert out.exit_code == 0, out.output
    board = (results / "LEADERBOARD.md").read_text()
    assert "another suite than the public one" in board and "frozen public suite" not in board
