"""Online-IK and Online-reachability: their choices against scripted tools, the paper's R, and real episodes."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dgbench import __version__
from dgbench.api import AgentError, GraspIK, IterationState, MetaParams, Observation, PlanOutcome, Tools
from dgbench.api import tuned as tf
from dgbench.plugins import make_agent
from dgbench.tuning import tuned_file
from dgbench_agents.online_ik import OnlineIKAgent, segment_centres
from dgbench_agents.online_reachability import OnlineReachabilityAgent, reachability

ROOT = Path(__file__).resolve().parent.parent
CENTRES = (4 / 3, 4.0, 20 / 3)


class ScriptedTools(Tools):
    """Tools whose answers are scripted per look-ahead, recording every call an agent makes.

    A predicted pose carries its look-ahead in x, so `grasp_ik` knows which centre it is asked about.
    """

    def __init__(self, ik=(), plans=None):
        self.ik = set(ik)  # look-aheads whose pose has a grasp IK
        self.plans = {k: list(v) for k, v in (plans or {}).items()}  # look-ahead -> PlanOutcomes, in order
        self.calls = []

    def now(self):
        return 0.0

    def time_left(self):
        return 90.0

    def predict(self, look_ahead):
        self.calls.append(("predict", look_ahead))
        return np.array([look_ahead, 0, 0, 0, 0, 0, 1.0])

    def predict_many(self, look_aheads):
        self.calls.append(("predict_many", tuple(look_aheads)))
        return np.array([[t, 0, 0, 0, 0, 0, 1.0] for t in look_aheads])

    def grasp_ik(self, object_pose):
        la = float(object_pose[0])
        self.calls.append(("grasp_ik", la))
        found = any(math.isclose(la, k) for k in self.ik)
        return GraspIK(True, np.zeros(6), np.zeros(7)) if found else GraspIK(False)

    def plan(self, look_ahead, budget):
        self.calls.append(("plan", look_ahead, budget))
        key = next(k for k in self.plans if math.isclose(k, look_ahead))
        return self.plans[key].pop(0)


def obs(tools):
    return Observation.from_history([IterationState.zeros()], tools)


def test_segments_split_the_predictable_range_at_their_centres():
    assert segment_centres(3) == pytest.approx(CENTRES)
    assert segment_centres(1) == (4.0,) and segment_centres(4) == (1.0, 3.0, 5.0, 7.0)
    with pytest.raises(ValueError, match="segments=0"):
        segment_centres(0)


# ---------------------------------------------------------------- Online-IK


def test_online_ik_takes_the_farthest_centre_with_an_ik():
    agent = OnlineIKAgent(time_budget=1.0)
    only_second = ScriptedTools(ik=[4.0])
    assert agent.act(obs(only_second)) == MetaParams(4.0, 1.0)
    # one batched prediction of the three centres, then IK from the farthest inwards, stopping at the first found
    assert only_second.calls == [("predict_many", pytest.approx(CENTRES)), ("grasp_ik", pytest.approx(20 / 3)), ("grasp_ik", 4.0)]
    assert agent.act(obs(ScriptedTools(ik=CENTRES))).look_ahead == pytest.approx(20 / 3)
    assert agent.act(obs(ScriptedTools(ik=[4 / 3, 4.0]))).look_ahead == 4.0


def test_online_ik_without_any_ik_takes_the_nearest_centre():
    tools = ScriptedTools()
    assert OnlineIKAgent(time_budget=0.5).act(obs(tools)) == MetaParams(pytest.approx(4 / 3), 0.5)
    assert [c[0] for c in tools.calls] == ["predict_many", "grasp_ik", "grasp_ik", "grasp_ik"]


# ---------------------------------------------------------------- Online-reachability


def test_reachability_is_the_papers_formula():
    ok, fail = (lambda t: PlanOutcome(True, t)), PlanOutcome(False, 0.7)
    assert reachability([ok(0.2), ok(0.4), fail], 1.0) == pytest.approx(1 - (0.2 + 0.4 + 1.0) / 3)
    assert reachability([fail, fail, fail], 1.0) == 0.0  # a failure spends the whole budget, whatever it reports
    assert reachability([ok(0.1)] * 4, 0.5) == pytest.approx(0.8)
    assert reachability([ok(0.5)], 0.5) == 0.0


def test_online_reachability_takes_the_most_reachable_ik_valid_centre():
    ok, fail = (lambda t: PlanOutcome(True, t)), PlanOutcome(False, 0.3)
    tools = ScriptedTools(ik=[4.0, 20 / 3], plans={4.0: [ok(0.05), ok(0.1), fail], 20 / 3: [fail, ok(0.2), fail]})
    agent = OnlineReachabilityAgent(attempts=3, time_budget=1.0, reach_budget=0.3)
    assert agent.act(obs(tools)) == MetaParams(4.0, 1.0)
    plans = [c for c in tools.calls if c[0] == "plan"]
    # M = 3 attempts, with the reachability budget, only towards the IK-valid centres; none towards 4/3 s
    assert len(plans) == 6 and {c[2] for c in plans} == {0.3}
    assert {round(c[1], 6) for c in plans} == {4.0, round(20 / 3, 6)}
    assert sum(1 for c in tools.calls if c[0] == "grasp_ik") == 3  # every centre's IK, for the candidates


def test_online_reachability_ties_and_all_failures_fall_back_to_the_farthest_then_nearest():
    fail = PlanOutcome(False, 1.0)
    tools = ScriptedTools(ik=[4 / 3, 4.0], plans={4 / 3: [fail] * 2, 4.0: [fail] * 2})
    agent = OnlineReachabilityAgent(attempts=2, time_budget=1.0)
    assert agent.reach_budget == 1.0  # defaults to the time budget
    assert agent.act(obs(tools)).look_ahead == 4.0  # R = 0 for both: the farther, as Online-IK would
    nothing = ScriptedTools()
    assert agent.act(obs(nothing)).look_ahead == pytest.approx(4 / 3)
    assert not [c for c in nothing.calls if c[0] == "plan"]


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="attempts=0"):
        OnlineReachabilityAgent(attempts=0, time_budget=1.0)
    with pytest.raises(ValueError, match="reach_budget"):
        OnlineReachabilityAgent(time_budget=0.0)  # R would divide by a zero budget
    with pytest.raises(ValueError, match="time_budget=5"):
        OnlineIKAgent(time_budget=5)


# ---------------------------------------------------------------- the time budget from the grid search


def test_time_budget_comes_from_the_grid_search_file(tmp_path):
    path = tuned_file.write(tf.Tuned("grid_search", "blocks_3_6", 3.0, 1.5, tf.Objective(0.5, 0.4, 0.6, 100), tf.Protocol(100, 8),
                             f"v-{__version__}", __version__, "virtual", "dgbench tune grid"), tmp_path / "grid.json")
    assert OnlineIKAgent(tuned=str(path)).time_budget == 1.5
    r = OnlineReachabilityAgent(tuned=str(path))
    assert (r.time_budget, r.reach_budget) == (1.5, 1.5)
    assert OnlineIKAgent(time_budget=0.7, tuned=str(tmp_path / "missing.json")).time_budget == 0.7  # not read when given
    with pytest.raises(AgentError, match=r"missing.json does not exist.*dgbench tune grid.*--param time_budget="):
        make_agent("online_ik", {"tuned": str(tmp_path / "missing.json")})


def test_baseline_agents_import_nothing_of_the_simulator():
    code = (
        "import sys, dgbench_agents.grid_search, dgbench_agents.bo, dgbench_agents.online_ik, dgbench_agents.online_reachability\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('pybullet', 'smac') or m.startswith(('dgbench.sim', 'dgbench.pipeline', 'dgbench.collision', 'dgbench.tuning'))]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


# ---------------------------------------------------------------- real episodes: every tool call is charged


@pytest.fixture(scope="module")
def episode_parts():
    from dgbench.pipeline.clock import COST_MODEL
    from dgbench.pipeline.episode import EpisodeConfig, run_episode
    from dgbench.scenario.format import Trial
    from dgbench.scenario.grasps import load_grasps
    from dgbench.scenario.setups import HOME
    from dgbench.scenario.trajectory import TrajectoryParams

    trial = Trial(0, 7, "tomato_soup_can", 0.0, TrajectoryParams("linear", 0.0, 0.5, 1.0, 1, 0.03), (), tuple(HOME))
    grasps = load_grasps()["tomato_soup_can"]
    return lambda agent, cap: run_episode("test", trial, agent, agent.name, grasps, EpisodeConfig(time_cap=cap)), COST_MODEL


def test_online_ik_runs_a_real_episode_and_its_predictions_and_ik_are_charged(episode_parts):
    run, cost = episode_parts
    r = run(OnlineIKAgent(time_budget=0.5), 4.0)
    assert r.trial.outcome != "error", r.trial.error
    assert all(any(math.isclose(x.look_ahead, c) for c in CENTRES) for x in r.iterations)
    # each iteration: the agent's batched prediction of the three centres, then the pipeline's own
    assert r.trial.t_prediction == pytest.approx(2 * r.trial.iterations * cost.predictor_call)
    assert r.trial.t_ik > 0


def test_online_reachability_runs_a_real_episode_and_its_planning_attempts_are_charged(episode_parts):
    run, cost = episode_parts
    agent = OnlineReachabilityAgent(attempts=2, time_budget=0.3, reach_budget=0.05)
    r = run(agent, 2.0)
    assert r.trial.outcome != "error", r.trial.error
    pipeline_planning = sum(x.plan_time for x in r.iterations)
    assert r.trial.t_motion_planning > pipeline_planning  # the reachability attempts were charged on top
    assert r.trial.t_prediction > 2 * r.trial.iterations * cost.predictor_call  # and their predictions


def test_list_agents_says_what_each_agent_reads_by_default():
    from dgbench_agents.grid_search import GridSearchAgent
    from dgbench_agents.mc import MCTLAgent
    from dgbench_agents.online_ik import OnlineIKAgent
    from dgbench_agents.random_agent import RandomAgent

    assert GridSearchAgent.reads().startswith("dgbench/data/tuned/grid_search.json")
    assert "grid_search.json" in OnlineIKAgent.reads()
    assert MCTLAgent.reads().startswith("dgbench/data/mc/tl.zip")
    assert RandomAgent.reads() == ""
