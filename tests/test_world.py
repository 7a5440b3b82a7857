"""The PyBullet world of a trial: builds clean, the belt carries the target, contacts and
knock-over are detected."""

import math

import numpy as np
import pybullet as p
import pytest

from dgbench import kinematics
from dgbench.scenario.format import Trial
from dgbench.scenario.obstacle import Obstacle
from dgbench.scenario.setups import CONVEYOR_TOP, HOME, SETUPS
from dgbench.scenario.suites import load_setup
from dgbench.scenario.trajectory import TrajectoryParams
from dgbench.sim.world import PHYSICS_DT, World


def trial(kind="linear", obstacles=(), start=HOME, obj="tomato_soup_can", speed=0.05):
    r = 0.8 if kind == "circular" else 0.5
    length = 1.5 if kind == "circular" else 1.0
    return Trial(0, 1, obj, 0.0, TrajectoryParams(kind, 0.0, r, length, 1, speed), tuple(obstacles), tuple(start))


@pytest.mark.parametrize("setup", list(SETUPS))
def test_first_trials_build_without_initial_collision(setup):
    s = load_setup(setup)
    for t in s.trials[:3]:
        w = World(t)
        try:
            assert w.initial_collisions() == [], (setup, t.trial_id)
            assert not w.target_knocked_over()
        finally:
            w.close()


@pytest.mark.parametrize("kind", ["linear", "rectangular", "circular"])
def test_belt_carries_the_target_by_friction(kind):
    w = World(trial(kind, speed=0.06 if kind != "circular" else 0.1))
    try:
        p0, _ = w.target_pose()
        w.advance(6.0)
        assert w.time == pytest.approx(6.0, abs=PHYSICS_DT)
        p1, _ = w.target_pose()
        expected = w.trajectory.position(w.time)
        assert np.linalg.norm(p1[:2] - p0[:2]) > 0.2  # it really moved
        assert np.linalg.norm(p1[:2] - expected[:2]) < 0.01  # rides with the platform
        assert abs(p1[2] - CONVEYOR_TOP) < 0.005
        assert not w.target_knocked_over()
    finally:
        w.close()


def test_advance_keeps_the_remainder():
    w = World(trial())
    try:
        for _ in range(10):
            w.advance(0.013)
        assert abs(w.time - 0.13) <= PHYSICS_DT
        w.advance(0.0)
        assert abs(w.time - 0.13) <= PHYSICS_DT
        with pytest.raises(ValueError):
            w.advance(float("nan"))
    finally:
        w.close()


def test_knocked_over_target_is_detected():
    w = World(trial())
    try:
        pos, _ = w.target_pose()
        body = w.target
        q = p.getQuaternionFromEuler([math.pi / 2, 0, 0])
        p.resetBasePositionAndOrientation(body, [pos[0], pos[1], 0.1], q, physicsClientId=w.client)
        assert w.target_knocked_over()
    finally:
        w.close()


def test_arm_obstacle_contact_is_reported():
    tcp = kinematics.fk(np.array(HOME))[:3, 3]
    box = Obstacle("box", tuple(float(v) for v in tcp), (0.0, 0.0, 0.0, 1.0), (0.08, 0.08, 0.08))
    w = World(trial(obstacles=[box]))
    try:
        assert w.initial_collisions(), "gripper inside a box must be reported"
        p.performCollisionDetection(physicsClientId=w.client)
        contacts = w.robot_obstacle_contacts()
        assert contacts and all(c.body_b == w.obstacles[0] for c in contacts)
    finally:
        w.close()
