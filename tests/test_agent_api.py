"""The agents API: observation layout, the bad-action rule, registry and plugin loading, built-ins."""

from __future__ import annotations

import importlib.metadata as metadata
import math
import pickle
import re
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import tomllib

import dgbench.api.observation as observation_module
from dgbench.api import (
    FLAT_DIM,
    HISTORY,
    OBS_DIM,
    OBS_LAYOUT,
    Agent,
    AgentError,
    EpisodeInfo,
    IterationState,
    MetaParams,
    NullTools,
    Observation,
    ToolsUnavailable,
    agent_label,
    pad_obstacles,
    sanitize,
)
from dgbench.plugins import GROUP, list_agents, make_agent, parse_param_args, prepare_agent, resolve

ROOT = Path(__file__).resolve().parents[1]
SLICES = dict(OBS_LAYOUT)
BUILTINS = {
    "random": "dgbench_agents.random_agent:RandomAgent",
    "fixed": "dgbench_agents.fixed:FixedAgent",
    "grid_search": "dgbench_agents.grid_search:GridSearchAgent",
    "bo": "dgbench_agents.bo:BOAgent",
    "online_ik": "dgbench_agents.online_ik:OnlineIKAgent",
    "online_reachability": "dgbench_agents.online_reachability:OnlineReachabilityAgent",
    "mc_t": "dgbench_agents.mc:MCTAgent",
    "mc_l": "dgbench_agents.mc:MCLAgent",
    "mc_tl": "dgbench_agents.mc:MCTLAgent",
}


def make_state(iteration: int, rng: np.random.Generator, n_obstacles: int = 3) -> IterationState:
    """A state whose every field holds distinct random values (so a misplaced field shows)."""
    r = lambda *shape: rng.uniform(-1, 1, shape)  # noqa: E731
    d = lambda: rng.uniform(0.05, 1.0)  # noqa: E731  distances and durations are positive
    obstacles, mask = pad_obstacles(r(n_obstacles, 10))
    return IterationState(
        joints=r(6), ee_pose=r(7), target_velocity=r(3), target_distance=d(), target_pose=r(7),
        target_bbox=r(3), predicted_pose=r(7), predicted_distance=d(), obstacles=obstacles,
        obstacle_mask=mask, prev_look_ahead=d(), prev_time_budget=d(), prev_plan_success=True,
        prev_plan_time=d(), prev_grasp_success=False, prev_grasp_pose=r(7), prev_grasp_time=d(),
        prev_grasp_ik=r(6), prev_ik_distance=d(), time=0.25 * iteration, iteration=iteration,
    )


def info(seed: int = 7) -> EpisodeInfo:
    return EpisodeInfo(setup="3-6_random_blocks", seed=seed, object="mustard_bottle")


# --- observation -----------------------------------------------------------------------------


def test_layout_covers_every_field_once_in_order():
    names = [n for n, _ in OBS_LAYOUT]
    assert names == [f.name for f in fields(IterationState)] + ["valid"]
    stops = [s.start for _, s in OBS_LAYOUT[1:]]
    assert stops == [s.stop for _, s in OBS_LAYOUT[:-1]] and OBS_LAYOUT[0][1].start == 0
    assert OBS_DIM == 113 and FLAT_DIM == HISTORY * OBS_DIM


def test_docstring_table_matches_layout():
    rows = re.findall(r"^\| (\d+):(\d+) \| (\w+) \|", observation_module.__doc__, re.M)
    assert [(name, slice(int(a), int(b))) for a, b, name in rows] == list(OBS_LAYOUT)


def test_named_fields_land_at_documented_slices_and_round_trip():
    rng = np.random.default_rng(0)
    states = [make_state(i, rng, n_obstacles=i % 6) for i in range(7)]
    obs = Observation.from_history(states)
    flat = obs.flat()
    assert flat.dtype == np.float32 and flat.shape == (FLAT_DIM,)
    grid = flat.reshape(HISTORY, OBS_DIM)
    for row, state in zip(grid, states[-HISTORY:]):  # the last 5, oldest first
        for name, cols in OBS_LAYOUT:
            expected = 1.0 if name == "valid" else np.ravel(getattr(state, name)).astype(np.float32)
            np.testing.assert_array_equal(row[cols], expected, err_msg=name)
    back = Observation.from_array(flat)
    np.testing.assert_array_equal(back.flat(), flat)
    assert back.valid == obs.valid and back.iteration == 6
    assert back.latest.prev_plan_success is True and back.latest.prev_grasp_success is False
    np.testing.assert_array_equal(back.latest.obstacle_mask, states[-1].obstacle_mask)


def test_padding_and_mask_at_episode_start():
    rng = np.random.default_rng(1)
    obs = Observation.from_history([make_state(0, rng), make_state(1, rng)])
    assert obs.valid == (False, False, False, True, True)
    stacked = obs.stacked()
    assert stacked.shape == (HISTORY, OBS_DIM)
    assert not stacked[:3].any()  # padding rows are all zeros, valid included
    assert (stacked[3:, SLICES["valid"]] == 1).all()
    assert obs.history[0].target_distance == 0.0 and not obs.history[0].obstacle_mask.any()
    assert obs.latest.iteration == 1 and obs.time == 0.25


def test_obstacle_padding_and_validation():
    block, mask = pad_obstacles(np.ones((2, 10)))
    assert block.shape == (5, 10) and mask.tolist() == [True, True, False, False, False] and not block[2:].any()
    with pytest.raises(ValueError, match="at most 5"):
        pad_obstacles(np.ones((6, 10)))
    state = make_state(0, np.random.default_rng(2))
    with pytest.raises(ValueError, match="joints"):
        IterationState(**{**{f.name: getattr(state, f.name) for f in fields(state)}, "joints": np.zeros(5)})
    with pytest.raises(ValueError):
        state.joints[0] = 1.0  # stored read-only
    with pytest.raises(ValueError, match="padding only before"):
        Observation(history=(state,) * 5, valid=(True, False, True, True, True))
    with pytest.raises(ValueError, match="at least"):
        Observation.from_history([])


def test_null_tools_refuse_clearly():
    obs = Observation.from_history([make_state(0, np.random.default_rng(3))])
    assert isinstance(obs.tools, NullTools)
    with pytest.raises(ToolsUnavailable, match=r"predict\(2.0\).*no tools"):
        obs.tools.predict(2.0)
    with pytest.raises(ToolsUnavailable):
        obs.tools.plan(1.0, 1.0)


def test_api_imports_nothing_of_the_simulator():
    code = (
        "import sys, dgbench.api, dgbench_agents.random_agent, dgbench_agents.fixed\n"
        "bad = [m for m in sys.modules if m.split('.')[0] == 'pybullet' or m.startswith(('dgbench.sim', 'dgbench.pipeline', 'dgbench.collision'))]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


# --- the bad-action rule ---------------------------------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_action_raises_naming_agent(bad):
    with pytest.raises(AgentError, match=r"agent 'my_bot'.*look_ahead=(nan|inf|-inf)"):
        sanitize(MetaParams(bad, 1.0), "my_bot")
    with pytest.raises(AgentError, match=r"agent 'my_bot'.*time_budget"):
        sanitize(MetaParams(1.0, np.float32(bad)), "my_bot")


def test_out_of_range_is_clipped_and_flagged():
    assert sanitize(MetaParams(9.5, -1.0), "a") == (MetaParams(8.0, 0.0), True)
    assert sanitize(MetaParams(np.float32(2.0), 1), "a") == (MetaParams(2.0, 1.0), False)
    assert sanitize(MetaParams(0.0, 4.0), "a") == (MetaParams(0.0, 4.0), False)
    params, _ = sanitize(MetaParams(np.float64(3.0), np.int64(2)), "a")
    assert type(params.look_ahead) is float and type(params.time_budget) is float


def test_wrong_return_type_raises_naming_agent_and_type():
    with pytest.raises(AgentError, match=r"agent 'x'.*returned builtins.tuple, expected MetaParams"):
        sanitize((2.0, 1.0), "x")
    with pytest.raises(AgentError, match=r"agent 'x'.*look_ahead='2'.*str"):
        sanitize(MetaParams("2", 1.0), "x")


# --- registry and plugins --------------------------------------------------------------------


def install_dist(root: Path, monkeypatch, name: str, entry_points: dict[str, str]) -> None:
    """A distribution that exists only as a .dist-info on a temporary sys.path entry."""
    info_dir = root / f"{name.replace('-', '_')}-0.1.0.dist-info"
    info_dir.mkdir(parents=True)
    (info_dir / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1.0\n")
    lines = "".join(f"{k} = {v}\n" for k, v in entry_points.items())
    (info_dir / "entry_points.txt").write_text(f"[{GROUP}]\n{lines}")
    monkeypatch.syspath_prepend(str(root))


@pytest.fixture
def builtins(tmp_path, monkeypatch):
    """The built-ins as entry points, whether or not dgbench's own metadata declares them yet."""
    install_dist(tmp_path / "builtins", monkeypatch, "dgbench-test-builtins", BUILTINS)


def test_builtins_resolve_through_entry_points(builtins):
    for name in BUILTINS:
        source = resolve(name)
        assert source.name == name and source.cls.name == name
        assert source.origin.startswith(f"entry point {GROUP} from distribution ")
    listed = {s.name: s for s in list_agents()}
    assert {"fixed", "random"} <= set(listed) and listed["fixed"].error is None
    assert listed["random"].summary.startswith("Uniform look-ahead")


def test_builtins_declared_by_dgbench_distribution():
    declared = {ep.name: ep.value for ep in metadata.distribution("dgbench").entry_points if ep.group == GROUP}
    if not declared:
        pytest.skip("dgbench's pyproject.toml does not declare the dgbench.agents entry points yet")
    assert declared == BUILTINS


def test_load_from_file_path(monkeypatch):
    monkeypatch.chdir(ROOT)
    spec = "examples/heuristic_agent.py:SlowDownNearObstacles"
    source = resolve(spec)
    assert source.name == "slow_down_near_obstacles"
    assert source.origin == f"file path {ROOT / 'examples' / 'heuristic_agent.py'}"
    assert resolve(str(ROOT / spec)).cls is source.cls  # one module per file, however it is spelled
    agent = make_agent(spec, {"budget": "0.5"})
    assert agent.budget == 0.5
    agent.reset(info())
    base = make_state(0, np.random.default_rng(4), n_obstacles=0)

    def decide(target_distance: float, obstacle_offset: float | None) -> MetaParams:
        rows = [] if obstacle_offset is None else [[*(base.ee_pose[:3] + [obstacle_offset, 0, 0]), 0, 0, 0, 1, 0.1, 0.1, 0.1]]
        obstacles, mask = pad_obstacles(rows)
        values = {f.name: getattr(base, f.name) for f in fields(base)}
        state = IterationState(**{**values, "target_distance": target_distance, "obstacles": obstacles, "obstacle_mask": mask})
        params, clipped = sanitize(agent.act(Observation.from_history([state])), source.name)
        assert not clipped
        return params

    assert decide(0.1, None).look_ahead < decide(1.0, None).look_ahead == 2.0
    assert decide(1.0, 0.1).time_budget == 2.5 and decide(1.0, 1.0).time_budget == 0.5


def test_file_path_errors(tmp_path):
    (tmp_path / "broken.py").write_text("raise RuntimeError('boom')\n")
    (tmp_path / "ok.py").write_text("class Good:\n    def reset(self, info): pass\n    def act(self, obs): pass\n")
    with pytest.raises(AgentError, match="no such file"):
        resolve(f"{tmp_path / 'missing.py'}:A")
    with pytest.raises(AgentError, match="RuntimeError: boom"):
        resolve(f"{tmp_path / 'broken.py'}:A")
    with pytest.raises(AgentError, match="defines no 'Bad'; agent classes there: Good"):
        resolve(f"{tmp_path / 'ok.py'}:Bad")
    assert resolve(f"{tmp_path / 'ok.py'}:Good").name == "Good"  # no `name`: the class name
    with pytest.raises(AgentError, match="path/to/file.py:ClassName"):
        resolve("some.module:Class")


@pytest.fixture
def my_agent_dist(tmp_path, monkeypatch):
    """examples/my_agent as if pip-installed: its own pyproject's entry points, its package on sys.path."""
    project = tomllib.loads((ROOT / "examples/my_agent/pyproject.toml").read_text())["project"]
    install_dist(tmp_path, monkeypatch, project["name"], project["entry-points"][GROUP])
    monkeypatch.syspath_prepend(str(ROOT / "examples/my_agent"))
    yield
    sys.modules.pop("my_agent", None)


def test_load_from_installed_plugin(my_agent_dist):
    source = resolve("my_agent")
    assert source.origin == f"entry point {GROUP} from distribution dgbench-my-agent 0.1.0"
    agent = make_agent("my_agent", {"ee_speed": "0.5"})
    agent.reset(info())
    state = make_state(0, np.random.default_rng(5))
    params, _ = sanitize(agent.act(Observation.from_history([state])), "my_agent")
    assert params == MetaParams(state.target_distance / 0.5, 1.0)
    assert "my_agent" in {s.name for s in list_agents()}


def test_broken_and_ambiguous_entry_points_are_listed_not_fatal(tmp_path, monkeypatch):
    install_dist(tmp_path / "a", monkeypatch, "dist-a", {"broken": "no_such_module_xyz:Nope", "twice": "dgbench_agents.fixed:FixedAgent"})
    install_dist(tmp_path / "b", monkeypatch, "dist-b", {"twice": "dgbench_agents.random_agent:RandomAgent"})
    listed = {s.name: s for s in list_agents()}
    assert listed["broken"].cls is None and "ModuleNotFoundError" in listed["broken"].error
    assert "dist-a" in listed["broken"].origin
    assert "ambiguous" in listed["twice"].error
    with pytest.raises(AgentError, match="agent 'broken'.*no_such_module_xyz"):
        resolve("broken")


def test_unknown_agent_lists_known_names_and_file_form(builtins):
    with pytest.raises(AgentError, match=r"agent 'nope': unknown agent.*fixed.*random.*file.py:ClassName") as e:
        make_agent("nope", {})
    assert "agent 'nope'" in str(e.value)


def test_bad_params_give_clear_errors(builtins):
    with pytest.raises(AgentError, match=r"agent 'fixed': unknown parameter 'lookahead'; accepted parameters: look_ahead: float, time_budget: float"):
        make_agent("fixed", {"lookahead": "2", "time_budget": "1"})
    with pytest.raises(AgentError, match=r"agent 'fixed': parameter look_ahead='two': expected a number"):
        make_agent("fixed", {"look_ahead": "two", "time_budget": "1"})
    with pytest.raises(AgentError, match=r"agent 'fixed': missing required parameter\(s\) time_budget"):
        make_agent("fixed", {"look_ahead": "2"})
    with pytest.raises(AgentError, match=r"agent 'fixed': parameters .*look_ahead=9.0 is outside \[0, 8\]"):
        make_agent("fixed", {"look_ahead": "9", "time_budget": "1"})
    with pytest.raises(AgentError, match=r"agent 'random': unknown parameter 'x'; accepted parameters: none"):
        make_agent("random", {"x": "1"})


def test_param_conversion(tmp_path):
    (tmp_path / "typed.py").write_text(
        "from dgbench.api import Agent\n"
        "class Typed(Agent):\n"
        "    name = 'typed'\n"
        "    def __init__(self, n: int = 1, flag: bool = False, label: str = 'a', x: float | None = None, guess=0.5, **rest):\n"
        "        self.values = dict(n=n, flag=flag, label=label, x=x, guess=guess, **rest)\n"
        "    def act(self, obs): ...\n"
    )
    spec = f"{tmp_path / 'typed.py'}:Typed"
    agent = make_agent(spec, {"n": "3", "flag": "yes", "label": "42", "x": "none", "guess": "2", "other": "true"})
    assert agent.values == {"n": 3, "flag": True, "label": "42", "x": None, "guess": 2.0, "other": True}
    assert make_agent(spec, {"x": "1e-3", "n": 5}).values["x"] == 0.001
    with pytest.raises(AgentError, match=r"parameter n='2.5': expected an integer"):
        make_agent(spec, {"n": "2.5"})
    with pytest.raises(AgentError, match=r"parameter flag='maybe': expected a boolean"):
        make_agent(spec, {"flag": "maybe"})
    assert parse_param_args(["a=1", "b=x=y"]) == {"a": "1", "b": "x=y"}
    with pytest.raises(ValueError, match="key=value"):
        parse_param_args(["a"])
    with pytest.raises(ValueError, match="twice"):
        parse_param_args(["a=1", "a=2"])


# --- built-in agents -------------------------------------------------------------------------


def test_random_is_deterministic_per_seed_and_in_range(builtins):
    obs = Observation.from_history([make_state(0, np.random.default_rng(6))])

    def episode(seed: int) -> list[MetaParams]:
        agent = make_agent("random", {})
        agent.reset(info(seed))
        return [agent.act(obs) for _ in range(20)]

    first = episode(11)
    assert first == episode(11) and first != episode(12)
    for p in first:
        assert sanitize(p, "random") == (p, False)
    agent = make_agent("random", {})
    agent.reset(info(11))
    agent.act(obs)
    agent.reset(info(11))  # reset restarts the sequence
    assert agent.act(obs) == first[0]


def test_fixed_validates_and_repeats(builtins):
    agent = make_agent("fixed", {"look_ahead": "2", "time_budget": "1.0"})
    assert isinstance(agent, Agent)
    obs = Observation.from_history([make_state(0, np.random.default_rng(7))])
    assert agent.act(obs) == agent.act(obs) == MetaParams(2.0, 1.0)
    from dgbench_agents.fixed import FixedAgent

    for bad in ({"look_ahead": -0.1, "time_budget": 1}, {"look_ahead": 2, "time_budget": 4.5}, {"look_ahead": math.nan, "time_budget": 1}):
        with pytest.raises(ValueError, match="outside"):
            FixedAgent(**bad)


# --- labels ----------------------------------------------------------------------------------


def test_agent_label_is_stable_and_safe():
    assert agent_label("fixed", {"look_ahead": 2, "time_budget": 1}) == "fixed_look_ahead=2_time_budget=1"
    assert agent_label("fixed", {"time_budget": "1.0", "look_ahead": 2.0}) == "fixed_look_ahead=2_time_budget=1"
    assert agent_label("fixed", {"look_ahead": 0.82, "time_budget": "0.78"}) == "fixed_look_ahead=0.82_time_budget=0.78"
    assert agent_label("random", {}) == "random"
    assert agent_label("x", {"model": "runs/a b.pt", "on": True}) == "x_model=runs%2Fa%20b.pt_on=true"
    assert agent_label("x", {"a": "1_b=2"}) != agent_label("x", {"a": 1, "b": 2})
    long = agent_label("x", {"k": "v" * 400})
    assert len(long) <= 160 and long != agent_label("x", {"k": "v" * 401})


def test_prepare_agent_for_workers(builtins):
    chosen = prepare_agent("fixed", {"time_budget": "1.0", "look_ahead": "2"})
    assert chosen.label == "fixed_look_ahead=2_time_budget=1"
    assert chosen.params == (("look_ahead", 2.0), ("time_budget", 1.0))
    again = pickle.loads(pickle.dumps(chosen))
    assert again == chosen and again.build().act(None) == MetaParams(2.0, 1.0)
    with pytest.raises(AgentError, match="outside"):
        prepare_agent("fixed", {"look_ahead": "8.5", "time_budget": "1"})


class _BrokenInit(Agent):
    def __init__(self):
        raise RuntimeError("no model here")

    def act(self, obs):
        return MetaParams(1.0, 1.0)


def test_an_agent_whose_init_raises_is_named_not_a_traceback(tmp_path, monkeypatch):
    import dgbench.plugins as plugins

    monkeypatch.setattr(plugins, "resolve", lambda spec: plugins.AgentSource("broken", _BrokenInit, "test"))
    with pytest.raises(AgentError, match=r"agent 'broken': __init__\(\) raised RuntimeError: \"no model here\" \(.*test_agent_api.py:\d+\)"):
        plugins.make_agent("broken")


def test_run_refuses_an_out_it_cannot_write_before_any_trial(tmp_path):
    from click.testing import CliRunner

    from dgbench.cli import main

    a_file = tmp_path / "file"
    a_file.write_text("x")
    base = ["run", "--agent", "fixed", "--param", "look_ahead=2", "--param", "time_budget=1", "--setup", "blocks_3_6",
            "--trials", "1"]
    for out, why in ((a_file, "not a folder"), (a_file / "under", "cannot create it"), (Path("/dev/null"), "not a folder")):
        done = CliRunner().invoke(main, [*base, "--out", str(out)])
        assert done.exit_code == 2 and why in done.output and "Traceback" not in done.output, done.output
