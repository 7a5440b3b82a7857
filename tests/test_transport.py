"""Kinematic transport: exact riding, collisions at the step they happen, dynamics near the target."""

import math

import numpy as np
import pytest

from dgbench import kinematics
from dgbench.collision.planning_scene import PlanningScene
from dgbench.pipeline.execution import PathFollower
from dgbench.pipeline.transport import Transport
from dgbench.scenario.format import Trial
from dgbench.scenario.obstacle import Obstacle
from dgbench.scenario.setups import HOME
from dgbench.scenario.trajectory import TrajectoryParams
from dgbench.sim.world import PHYSICS_DT, World


def world_of(kind="linear", obstacles=(), start=HOME):
    params = TrajectoryParams(kind, 30.0, 0.5 if kind != "circular" else 0.75, 1.0 if kind != "circular" else 1.5, 1,
                              0.05)
    return World(Trial(0, 5, "tomato_soup_can", 0.3, params, tuple(obstacles), tuple(start)))


def transport_of(w):
    return Transport(w, PlanningScene(), PlanningScene(), w.robot.gripper.link_ids)


@pytest.mark.parametrize("kind", ["linear", "circular"])
def test_the_target_rides_its_trajectory_exactly_while_the_arm_is_far(kind):
    w = world_of(kind)
    tr, motion = transport_of(w), PathFollower(w.robot)
    for _ in range(20):
        assert tr.run(15, motion)
        pos, quat = w.target_pose()
        rpos, rquat = w.riding_pose(w.time)
        # exact up to the rounding of PyBullet's frame transforms (centre of mass offset)
        assert np.allclose(pos, rpos, atol=1e-7) and abs(abs(float(np.dot(quat, rquat))) - 1.0) < 1e-7
    assert not tr.dynamic and tr.kinematic_steps == 300 and w.steps == 300
    assert w.time == pytest.approx(300 * PHYSICS_DT)


def test_a_motion_into_a_box_ends_with_a_collision_at_the_step_it_enters():
    # a box around where the TCP goes when the shoulder turns by a quarter turn
    q_goal = np.array(HOME) + np.array([math.pi / 2, 0, 0, 0, 0, 0])
    centre = kinematics.fk(q_goal)[:3, 3]
    box = Obstacle("box", tuple(float(x) for x in centre), (0.0, 0.0, 0.0, 1.0), (0.12, 0.12, 0.12))
    w = world_of(obstacles=[box])
    tr, motion = transport_of(w), PathFollower(w.robot)
    motion.follow(np.array([HOME, q_goal]))
    replay = PathFollower(w.robot)  # the same commands, checked one by one
    replay.follow(np.array([HOME, q_goal]))
    first = None
    with PlanningScene() as scene:
        scene.set_obstacles([box])
        for k in range(1, 400):
            replay.advance(PHYSICS_DT)
            if not scene.is_valid(replay.q):
                first = k
                break
    assert first is not None
    ok = True
    while ok and w.steps < 400:
        ok = tr.run(15, motion)
    assert not ok and w.steps == first
    assert np.allclose(w.robot.joint_positions(), replay.q)


def test_full_dynamics_near_the_target_and_back_once_clear():
    w = world_of()
    tr, motion = transport_of(w), PathFollower(w.robot)
    tr.run(15, motion)
    # a configuration whose TCP is just above the target: IK of a pose 4 cm over its top
    pos, _ = w.riding_pose(w.time + 15 * PHYSICS_DT)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # pointing down
    T[:3, 3] = pos + np.array([0.0, 0.0, w.object_spec.extents[2] + 0.04])
    sols = kinematics.ik(T, q_ref=np.array(HOME))
    assert len(sols)
    near = sols[0]
    w.robot.set_joints(near)
    motion = PathFollower(w.robot)
    assert tr.run(15, motion)
    assert tr.dynamic and tr.dynamic_steps > 0
    w.robot.set_joints(HOME)  # clear again
    motion = PathFollower(w.robot)
    tr.at_frame(motion)
    assert not tr.dynamic
