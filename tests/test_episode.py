"""The episode loop on small hand-made scenes, and the time model."""

import math

import pytest

from dgbench.api import Agent, MetaParams
from dgbench.pipeline.clock import COST_MODEL, CostModel
from dgbench.pipeline.episode import EpisodeConfig, run_episode
from dgbench.scenario.format import Trial
from dgbench.scenario.grasps import load_grasps
from dgbench.scenario.obstacle import Obstacle
from dgbench.scenario.setups import HOME
from dgbench.scenario.trajectory import TrajectoryParams
from dgbench.sim.world import PHYSICS_DT
from dgbench_agents.fixed import FixedAgent

GRASPS = load_grasps()


def easy(obstacles=(), obj="tomato_soup_can", theta=0.0):
    return Trial(0, 7, obj, 0.0, TrajectoryParams("linear", theta, 0.5, 1.0, 1, 0.03), tuple(obstacles), tuple(HOME))


def test_fixed_agent_grasps_on_an_easy_path():
    r = run_episode("test", easy(), FixedAgent(look_ahead=2, time_budget=1), "fixed", GRASPS["tomato_soup_can"])
    assert r.trial.outcome == "success", r.trial
    assert 0 < r.trial.grasp_time <= r.trial.episode_time
    assert r.trial.iterations == len(r.iterations) > 0
    assert r.trial.t_agent == pytest.approx(r.trial.iterations * COST_MODEL.agent_decision)


class Always(Agent):
    name = "always"

    def __init__(self, look_ahead, time_budget):
        self.p = MetaParams(look_ahead, time_budget)

    def act(self, obs):
        return self.p


FRAME = 1.0 / 16.0


def _next_start(row) -> float:
    """The frame rule: the world runs on by the charge (whole steps, at least one), then to
    the next frame; the next iteration starts there."""
    steps = round(row.sim_time / PHYSICS_DT) + max(1, math.ceil(row.charged / PHYSICS_DT - 1e-9))
    per_frame = round(FRAME / PHYSICS_DT)
    return math.ceil(steps / per_frame) * per_frame * PHYSICS_DT


def test_iterations_start_on_new_frames():
    r = run_episode("test", easy(), Always(1.0, 0.5), "always", GRASPS["tomato_soup_can"], EpisodeConfig(time_cap=3.0))
    frames = [x.sim_time / FRAME for x in r.iterations]
    assert all(f == pytest.approx(round(f), abs=1e-9) for f in frames)
    assert all(b > a for a, b in zip(frames, frames[1:]))  # never two in one frame
    for a, b in zip(r.iterations, r.iterations[1:]):  # no grasp ran in between: exactly the rule
        assert b.sim_time == pytest.approx(_next_start(a), abs=1e-9) or b.sim_time > _next_start(a)
    assert sum(b.sim_time == pytest.approx(_next_start(a), abs=1e-9) for a, b in zip(r.iterations, r.iterations[1:])) >= len(r.iterations) - 2


BLOCKS = [Obstacle("box", (x, 0.45, 0.3), (0.0, 0.0, 0.0, 1.0), (0.1, 0.1, 0.1)) for x in (-0.3, 0.0, 0.3)]
FACING_AWAY = (math.pi, -1.57, 1.57, -1.57, -1.57, 0.0)


def blocked():
    """The arm starts facing away from the path, a row of blocks beside it: no short plan."""
    return Trial(0, 11, "tomato_soup_can", 0.0, TrajectoryParams("linear", 0.0, 0.5, 1.0, 1, 0.02), tuple(BLOCKS), FACING_AWAY)


def test_a_plan_that_cannot_finish_in_its_budget_fails_charges_all_of_it_and_waits_for_a_frame():
    checks = 20
    budget = checks * COST_MODEL.collision_check
    r = run_episode("test", blocked(), Always(0.0, budget), "always", GRASPS["tomato_soup_can"], EpisodeConfig(time_cap=1.5))
    failed = [x for x in r.iterations if x.grasp_ok and not x.plan_success]
    assert failed and len(failed) == len([x for x in r.iterations if x.grasp_ok])
    for x in failed:
        assert x.plan_checks == checks
        assert x.plan_time == pytest.approx(budget, abs=1e-12)
    for a, b in zip(r.iterations, r.iterations[1:]):  # the world moved on by the whole charge, to the next frame
        assert b.sim_time == pytest.approx(_next_start(a), abs=1e-9)
    assert r.trial.outcome == "timeout"


def test_an_iteration_charged_over_several_frames_starts_the_next_on_the_first_frame_after_it():
    # a cost model whose agent decision alone is 0.2 s (3.2 frames): every iteration spans several
    slow = CostModel(name="test-slow-agent", agent_decision=0.2)
    r = run_episode("test", blocked(), Always(0.0, 0.001), "always", GRASPS["tomato_soup_can"],
                    EpisodeConfig(cost=slow, time_cap=3.0))
    assert len(r.iterations) > 5
    for a, b in zip(r.iterations, r.iterations[1:]):
        assert a.charged > 3 * FRAME
        assert b.sim_time == pytest.approx(_next_start(a), abs=1e-9)
        assert b.sim_time - a.sim_time == pytest.approx(4 * FRAME, abs=1e-9)  # 3.2 frames, then on to the 4th


class Raises(Agent):
    name = "raises"

    def act(self, obs):
        raise ZeroDivisionError("boom")


class ReturnsNaN(Agent):
    name = "nan"

    def act(self, obs):
        return MetaParams(float("nan"), 1.0)


class OutOfRange(Agent):
    name = "wide"

    def act(self, obs):
        return MetaParams(20.0, -1.0)


def test_an_agent_that_raises_ends_its_episode_with_a_named_error():
    r = run_episode("test", easy(), Raises(), "raises", GRASPS["tomato_soup_can"])
    assert r.trial.outcome == "error"
    assert "raises" in r.trial.error and "ZeroDivisionError" in r.trial.error and "boom" in r.trial.error


class Exits(Agent):
    def __init__(self, how):
        self.how = how

    def act(self, obs):
        raise self.how


@pytest.mark.parametrize("how", [SystemExit(3), KeyboardInterrupt()])
def test_an_agent_that_exits_or_interrupts_ends_its_episode_as_its_own_error(how):
    r = run_episode("test", easy(), Exits(how), "exits", GRASPS["tomato_soup_can"])
    assert r.trial.outcome == "error"
    assert "exits" in r.trial.error and type(how).__name__ in r.trial.error and "pipeline" not in r.trial.error


def test_an_agent_that_returns_nan_ends_its_episode_with_a_named_error():
    r = run_episode("test", easy(), ReturnsNaN(), "nan", GRASPS["tomato_soup_can"])
    assert r.trial.outcome == "error"
    assert "'nan'" in r.trial.error and "look_ahead" in r.trial.error


def test_out_of_range_actions_are_clipped_and_counted():
    r = run_episode("test", easy(), OutOfRange(), "wide", GRASPS["tomato_soup_can"], EpisodeConfig(time_cap=1.0))
    assert r.trial.clipped_actions == r.trial.iterations > 0
    assert all(x.look_ahead == 8.0 and x.time_budget == 0.0 for x in r.iterations)
    assert all(x.look_ahead_raw == 20.0 and x.time_budget_raw == -1.0 for x in r.iterations)


class UsesTools(Agent):
    """Asks the metered tools before deciding: every call must cost episode time."""

    name = "tools"

    def act(self, obs):
        tools = obs.tools
        t0 = tools.now()
        poses = tools.predict_many([0.0, 2.0, 4.0])
        ik = tools.grasp_ik(poses[1])
        outcome = tools.plan(2.0, 0.05)
        self.spent.append(tools.now() - t0)
        self.found = ik.found, outcome.success
        return MetaParams(2.0, 0.5)

    def reset(self, info):
        self.spent = []


def test_tool_calls_are_charged_to_the_clock():
    agent = UsesTools()
    plain = run_episode("test", easy(), Always(2.0, 0.5), "always", GRASPS["tomato_soup_can"], EpisodeConfig(time_cap=0.5))
    r = run_episode("test", easy(), agent, "tools", GRASPS["tomato_soup_can"], EpisodeConfig(time_cap=0.5))
    assert agent.spent[0] > COST_MODEL.predictor_call + COST_MODEL.ik_solve  # the predictions, IK and plan
    first, base = r.iterations[0], plain.iterations[0]
    # The pipeline's own plan costs a random amount here (OMPL is seeded per trial by the runner,
    # not in this process): what the first iteration charged besides it is the agent's tools more.
    assert first.charged - first.plan_time == pytest.approx(base.charged - base.plan_time + agent.spent[0], rel=1e-9)
    assert r.trial.t_prediction > plain.trial.t_prediction * (r.trial.iterations / plain.trial.iterations)


def test_wall_clock_charges_measured_time():
    r = run_episode("test", easy(), Always(2.0, 0.5), "always", GRASPS["tomato_soup_can"], EpisodeConfig(clock="wall", time_cap=1.0))
    assert r.trial.clock == "wall" and r.trial.outcome in ("timeout", "success")
    assert r.trial.t_agent > 0 and r.trial.t_agent != pytest.approx(r.trial.iterations * COST_MODEL.agent_decision)


def test_the_learned_predictor_is_the_default():
    from dgbench.pipeline.episode import Episode

    ep = Episode("test", easy(), "fixed", GRASPS["tomato_soup_can"])
    assert ep.predictor.name == "mlp"
    ep.fail("closed by the test")


class PlansInAWall(Agent):
    """Spends its decision on a failing plan through the tools: 0.2 s of wall-clock planning."""

    name = "wall_planner"

    def act(self, obs):
        obs.tools.plan(0.0, 0.2)
        return MetaParams(0.0, 0.0)


def test_wall_clock_charges_tool_calls_once():
    r = run_episode("test", blocked(), PlansInAWall(), "wall_planner", GRASPS["tomato_soup_can"],
                    EpisodeConfig(clock="wall", time_cap=0.5))
    assert r.trial.t_motion_planning > 0.01  # the tools' plans, booked as planning
    assert r.trial.t_agent < 0.2 * r.trial.t_motion_planning  # and not again inside the agent's own time
