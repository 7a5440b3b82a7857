"""The paper's sweeps: their points, their summaries from trial tables, and their figures."""

import pytest
from fake_runs import write_run

from dgbench.results.sweep_plot import draw_obstacles, draw_param_sweep
from dgbench.sweeps import OBSTACLE_SETUPS, fixed_pair, obstacle_points, param_sweep_points, summary

PNG = b"\x89PNG\r\n\x1a\n"


def test_param_sweeps_hold_the_tuned_pair_once_and_each_of_its_values():
    points = param_sweep_points("household", (1.5, 0.75))
    pairs = [dict(p.params) for p in points]
    assert len(pairs) == len({(p["look_ahead"], p["time_budget"]) for p in pairs})  # no point twice
    assert {p["time_budget"] for p in pairs if p["look_ahead"] == 1.5} == {0.05, 0.1, 0.25, 0.5, 0.75, 1, 2, 4}
    assert {p["look_ahead"] for p in pairs if p["time_budget"] == 0.75} == {0, 1, 1.5, 2, 3, 4, 6, 8}
    assert all(p.agent == "fixed" and p.setup == "household" for p in points)
    assert len(obstacle_points(["grid_search", "random"])) == 20 and OBSTACLE_SETUPS[0] == "blocks_0"
    assert fixed_pair("fixed_look_ahead=2_time_budget=0.25") == (2.0, 0.25) and fixed_pair("grid_search") is None


def test_summaries_and_figures_come_from_the_trial_tables(tmp_path):
    for n in range(3):
        write_run(tmp_path / "obstacles", "grid_search", range(4), setup=f"blocks_{n}")
        write_run(tmp_path / "obstacles", "random", range(4), setup=f"blocks_{n}")
    table = summary(tmp_path / "obstacles")
    assert sorted({r["setup"] for r in table.to_pylist()}) == ["blocks_0", "blocks_1", "blocks_2"]
    assert draw_obstacles(table, tmp_path / "o.png").read_bytes()[:8] == PNG
    for label in ("fixed_look_ahead=2_time_budget=0.5", "fixed_look_ahead=2_time_budget=1",
                  "fixed_look_ahead=4_time_budget=1"):
        write_run(tmp_path / "fig5", label, range(4))
    table = summary(tmp_path / "fig5")
    assert {(r["look_ahead"], r["time_budget"]) for r in table.to_pylist()} == {(2, 0.5), (2, 1), (4, 1)}
    assert draw_param_sweep(table, "blocks_3_6", (2.0, 1.0), tmp_path / "f.png").read_bytes()[:8] == PNG
    with pytest.raises(ValueError, match="no fixed run"):
        draw_param_sweep(table, "blocks_3_6", (3.0, 3.0), tmp_path / "g.png")


def _board_and_points(tmp_path):
    for label in ("fixed_look_ahead=2_time_budget=0.5", "fixed_look_ahead=4_time_budget=1"):
        write_run(tmp_path / "fig5", label, range(4))
    write_run(tmp_path / "board", "grid_search", range(10))  # a leaderboard run: more trials than the points


def _sweep_params(tmp_path, name):
    from click.testing import CliRunner

    from dgbench.cli import main

    return CliRunner().invoke(main, ["sweep", name, "--plot-only", "--at", "2", "1", "--out", str(tmp_path / "fig5"),
                                     "--trials", "4", "--with", str(tmp_path / "board"), "--figure", str(tmp_path / "f.png")],
                              terminal_width=200)


def _table_rows(output):
    return [[c.strip() for c in line.split("│")[1:5]] for line in output.splitlines() if "│" in line]


def test_sweep_params_prints_each_point_it_draws(tmp_path):
    _board_and_points(tmp_path)
    out = _sweep_params(tmp_path, "params")
    assert out.exit_code == 0, out.output
    # the centre's T_L first; the other agent on the points' 4 trials, not its 10
    assert _table_rows(out.output) == [["fixed", "2", "0.5", "4"], ["fixed", "4", "1", "4"], ["grid_search", "-", "-", "4"]]
    assert (tmp_path / "f.png").read_bytes()[:8] == PNG
    assert "deprecated" not in out.output and "is now" not in out.output


def test_sweep_fig5_is_a_hidden_alias_of_sweep_params(tmp_path):
    from click.testing import CliRunner

    from dgbench.cli import main

    _board_and_points(tmp_path)
    out = _sweep_params(tmp_path, "fig5")
    assert out.exit_code == 0, out.output
    assert "`dgbench sweep fig5` is now `dgbench sweep params`" in out.output
    assert _table_rows(out.output) == [["fixed", "2", "0.5", "4"], ["fixed", "4", "1", "4"], ["grid_search", "-", "-", "4"]]
    assert (tmp_path / "f.png").read_bytes()[:8] == PNG
    listed = CliRunner().invoke(main, ["sweep", "--help"], terminal_width=200)
    assert listed.exit_code == 0 and " params " in listed.output and "fig5" not in listed.output
