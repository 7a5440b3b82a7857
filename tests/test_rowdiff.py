"""`dgbench diff`: two runs compared field by field on their common trials."""

from __future__ import annotations

from click.testing import CliRunner

from dgbench.cli import main
from dgbench.results.diff import diff_runs
from tests.fake_runs import write_run as _run


def test_equal_runs_are_identical_on_common_trials_nan_included(tmp_path):
    a = _run(tmp_path / "a", "fixed", [0, 1, 2])
    b = _run(tmp_path / "b", "fixed", [1, 2, 3])
    d = diff_runs(a, b)
    assert d.identical and d.common == [1, 2] and d.only_a == [0] and d.only_b == [3]
    assert d.iteration_rows == 4 and not d.notes  # predicted_distance NaN == NaN


def test_a_changed_field_is_named_with_its_trial(tmp_path):
    a = _run(tmp_path / "a", "fixed", [0, 1])
    b = _run(tmp_path / "b", "fixed", [0, 1], t1=(5.5, 0.2))
    d = diff_runs(a, b)
    assert not d.identical
    assert d.trials == {"grasp_time": [(1, 5.0, 5.5)]}
    assert d.iterations == {"ee_target_distance": [(1, 1, 0.1, 0.2)]}


def test_agent_label_can_be_left_out_and_other_numerics_are_noted(tmp_path):
    a = _run(tmp_path / "a", "fixed_look_ahead=1_time_budget=0.5", [0, 1])
    b = _run(tmp_path / "b", "grid_search", [0, 1], numerics="n2")
    assert set(diff_runs(a, b).trials) == {"agent"}
    d = diff_runs(a, b, ignore=("agent",))
    assert d.identical and "other numerics" in d.notes[0]


def test_only_the_iteration_rows_both_runs_kept_are_compared(tmp_path):
    """A rerun with --iterations none (or sample) against a full run: its trial rows are
    compared, the iteration rows it did not keep are not called missing."""
    import dataclasses

    import pyarrow.parquet as pq

    from dgbench.results.store import iterations_path_for, read_run_meta, run_path_for

    a = _run(tmp_path / "a", "fixed", [0, 1])
    b = _run(tmp_path / "b", "fixed", [0, 1])
    iters = iterations_path_for(b)
    pq.write_table(pq.read_table(iters).slice(0, 0), iters)  # no rows kept
    assert not diff_runs(a, b).identical  # a full run with rows missing: they differ
    meta = dataclasses.replace(read_run_meta(b), iterations="none")
    run_path_for(b).write_text(meta.to_json())
    d = diff_runs(a, b)
    assert d.identical and d.iteration_rows == 0


def test_cli_exit_codes_and_messages(tmp_path):
    a = _run(tmp_path / "a", "fixed", [0, 1])
    b = _run(tmp_path / "b", "fixed", [0, 1], t0=(6.0, 0.1))
    runner = CliRunner()
    same = runner.invoke(main, ["diff", str(a), str(a)])
    assert same.exit_code == 0 and "identical" in same.output
    differ = runner.invoke(main, ["diff", str(a), str(b)])
    assert differ.exit_code == 1 and "grasp_time" in differ.output and "trial 0" in differ.output
    bad = runner.invoke(main, ["diff", str(a), str(b), "--ignore", "nonsense"])
    assert bad.exit_code == 2 and "nonsense" in bad.output
    folder = runner.invoke(main, ["diff", str(tmp_path / "a"), str(b)])
    assert folder.exit_code == 2 and "folder" in folder.output
    disjoint = _run(tmp_path / "c", "fixed", [5])
    none = runner.invoke(main, ["diff", str(a), str(disjoint)])
    assert none.exit_code == 1 and "no trial in common" in none.output
