"""`dgbench trace`: one trial's iterations drawn from one or more runs."""

from __future__ import annotations

import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from dgbench.cli import main
from dgbench.results.store import ResultsError
from dgbench.results.trace import draw_trace, load_trace
from tests.fake_runs import write_run


def test_a_trace_holds_that_trials_rows_in_order(tmp_path):
    run = write_run(tmp_path, "fixed", [0, 1, 2], t1=(5.5, 0.3))
    t = load_trace(run, 1)
    assert t.trial["trial_id"] == 1 and t.trial["grasp_time"] == 5.5
    assert [r["iteration"] for r in t.iterations] == [0, 1] and t.iterations[1]["ee_target_distance"] == 0.3
    path = draw_trace([t, load_trace(write_run(tmp_path / "b", "random", [1]), 1)], tmp_path / "t.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_what_cannot_be_traced_is_named(tmp_path):
    run = write_run(tmp_path, "fixed", [0])
    with pytest.raises(ResultsError, match="no trial 7"):
        load_trace(run, 7)
    with pytest.raises(ResultsError, match="a folder, not a run's trial file"):
        load_trace(tmp_path, 0)
    with pytest.raises(ResultsError, match="no such file"):
        load_trace(tmp_path / "gone.parquet", 0)
    it = run.with_name("fixed.iterations.parquet")
    table = pq.read_table(it)
    pq.write_table(table.slice(0, 1), it)  # one of the trial's two iteration rows lost
    with pytest.raises(ResultsError, match="1 iteration rows, its trial row says 2"):
        load_trace(run, 0)
    it.unlink()
    with pytest.raises(ResultsError, match="no iteration table"):
        load_trace(run, 0)


def test_cli_draws_and_refuses_mixed_setups(tmp_path):
    a = write_run(tmp_path / "a", "fixed", [0, 1])
    b = write_run(tmp_path / "b", "fixed", [0, 1], setup="household")
    runner = CliRunner()
    ok = runner.invoke(main, ["trace", str(a), "--trial", "1", "--out", str(tmp_path / "x.png")])
    assert ok.exit_code == 0, ok.output
    assert "success, 2 iterations" in ok.output and (tmp_path / "x.png").exists()
    mixed = runner.invoke(main, ["trace", str(a), str(b), "--trial", "1"])
    assert mixed.exit_code == 2 and "different setups" in mixed.output
    missing = runner.invoke(main, ["trace", str(a), "--trial", "9"])
    assert missing.exit_code == 2 and "no trial 9" in missing.output


def test_a_path_in_an_agents_label_is_shortened_to_its_file_name_in_the_legend():
    from dgbench.results.trace import short_agent

    assert short_agent("mc_tl_checkpoint=results%2Ftraining%2Fmc_tl%2Fseed_0%2Fsnapshots%2Fepisode_0005000.zip") == \
        "mc_tl_checkpoint=episode_0005000.zip"
    assert short_agent("mc_t_checkpoint=%2Ftmp%2Fa_b.zip_seed=3") == "mc_t_checkpoint=a_b.zip_seed=3"
    assert short_agent("fixed_look_ahead=2_time_budget=1") == "fixed_look_ahead=2_time_budget=1"
