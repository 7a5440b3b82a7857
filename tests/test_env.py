"""The gymnasium environment: the benchmark's own episode, one step per iteration."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from dgbench.learning.env import ENV_ID, MetaControlEnv  # noqa: E402
from dgbench.seeding import train_seed  # noqa: E402
from dgbench.setups import SETUPS, training_trial  # noqa: E402
from dgbench.suites import load_setup  # noqa: E402


@pytest.fixture(scope="module")
def env():
    e = MetaControlEnv()
    yield e
    e.close()


def _run(env, seed: int, action=(2.0, 1.0)):
    obs, info = env.reset(seed=seed)
    observations, rewards = [obs], []
    while True:
        obs, r, terminated, truncated, info = env.step(np.asarray(action, np.float32))
        observations.append(obs)
        rewards.append(r)
        if terminated or truncated:
            return observations, rewards, terminated, truncated, info


def test_passes_gymnasiums_env_checker(env):
    from gymnasium.utils.env_checker import check_env

    check_env(env, skip_render_check=True)
    assert env.action_space.low.tolist() == [0.0, 0.0] and env.action_space.high.tolist() == [8.0, 4.0]
    assert env.observation_space.shape == (565,)


def test_works_in_a_process_that_has_planned(env):
    """The episodes fork from the environment's own fresh server, not from this process."""
    from dgbench.pipeline import motion_planner
    from dgbench.pipeline.planning_scene import PlanningScene

    from dgbench.setups import HOME

    with PlanningScene() as scene:  # plan here first: this process can no longer seed OMPL
        motion_planner.plan(scene, HOME, np.asarray(HOME) + 0.1, budget_checks=50)
    obs, _ = env.reset(seed=4)
    assert obs.shape == (565,)


def test_registered_under_its_id():
    assert ENV_ID in gym.registry


def test_reward_is_one_only_for_a_lifted_object(env):
    _, rewards, terminated, truncated, info = _run(env, seed=3)
    assert all(r == 0.0 for r in rewards[:-1])
    assert rewards[-1] == (1.0 if info["outcome"] == "success" else 0.0)
    assert terminated == (info["outcome"] in ("success", "collision", "knocked_over", "error"))
    assert truncated == (not terminated)


def test_same_seed_same_actions_same_episode(env):
    a = _run(env, seed=11)
    b = _run(env, seed=11)
    assert len(a[0]) == len(b[0]) and all(np.array_equal(x, y) for x, y in zip(a[0], b[0]))
    assert a[1:] == b[1:]


def test_scenes_come_from_the_training_seed_space(env):
    env.reset(seed=0)
    index = env.scene_index
    from dgbench.sim.clearance import RobotClearance

    trial = training_trial(SETUPS["blocks_3_6"], index, RobotClearance())
    assert trial.seed == train_seed("blocks_3_6", index)
    frozen = {t.seed for t in load_setup("blocks_3_6").trials}
    assert trial.seed not in frozen
