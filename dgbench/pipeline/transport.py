"""Moving the world on between grasps: physics only where it decides something.

While no robot link can be within :data:`NEAR` of the target, nothing the physics engine
computes changes the episode: the target rides the conveyor undisturbed and the arm's joint
motors only track the command. So the world is not simulated there: the target and its
platform ride the trajectory exactly (:meth:`World.ride`), the arm sits at its commanded
configuration, and every physics step's configuration is checked against the *true*
obstacles with the planning scene's exact test (the same test the planner uses, without the
planning margin); one colliding configuration ends the episode with a collision, at that step.

Full dynamics take over, from the very step, once a configuration of the arm comes within
:data:`NEAR` of the target's bounding box (grown by how far the target moves in a frame), and
for the grasp. They hand back at a frame once the arm is clear again and the target still
rides its pose (within :data:`RIDE_TOLERANCE`): a target that was pushed stays simulated.

Kinematic steps are taken a frame at a time: the follower's commands for the frame's steps,
then one batched check of them against the obstacles and one against the target's
neighbourhood; a frame in which the arm does not move and was already clear is not checked
again against the (static) obstacles.
"""

from __future__ import annotations

import math

import numpy as np

from ..collision.planning_scene import PlanningScene
from ..scenario.obstacle import Obstacle
from ..sim.world import PHYSICS_DT, World
from .execution import PathFollower

NEAR = 0.05  # m: a link this close to the target's bounding box switches to full dynamics
RIDE_TOLERANCE = (0.003, math.radians(1.0))  # (m, rad) off the riding pose: back to kinematic
FRAME_SWEEP = 0.15 * 0.0625  # m: the farthest a target moves in one 16 Hz frame (0.15 m/s)


class Transport:
    """Steps one episode's world, kinematically or with full dynamics (see the module).

    ``obstacles``: a planning scene holding the trial's true obstacles; ``near``: an empty
    planning scene, given the target's neighbourhood box each frame. Both are the episode's,
    and their checks are never charged.
    """

    def __init__(self, world: World, obstacles: PlanningScene, near: PlanningScene, gripper_links):
        self.world = world
        self.obstacles = obstacles
        self.near = near
        self.gripper_links = frozenset(gripper_links)
        obstacles.set_obstacles(world.trial.obstacles)
        ex, ey, ez = world.object_spec.extents
        grow = 2.0 * (NEAR + FRAME_SWEEP)
        self._near_size = (ex + grow, ey + grow, ez + grow)
        self._half_height = ez / 2.0
        self.dynamic = False
        self._clear_at: np.ndarray | None = None  # a configuration known clear of the obstacles
        self.kinematic_steps = 0
        self.dynamic_steps = 0

    # ------------------------------------------------------------------ stepping

    def run(self, n: int, motion: PathFollower) -> bool:
        """n physics steps with the arm following ``motion``; False on a collision (the world
        then stands at the step that collided)."""
        if n <= 0:
            return True
        if self.dynamic:
            return self._dynamic(n, motion)
        return self._kinematic(n, motion)

    def _kinematic(self, n: int, motion: PathFollower) -> bool:
        w = self.world
        start = motion.state()
        states, Q = [], np.empty((n, 6))
        for i in range(n):
            motion.advance(PHYSICS_DT)
            states.append(motion.state())
            Q[i] = motion.q
        moved = self._clear_at is None or not (Q == self._clear_at).all()
        hit = self.obstacles.first_invalid(Q) if moved else None
        self._near_box(w.time + n * PHYSICS_DT / 2.0)
        close = self.near.first_invalid(Q)
        if close is not None and (hit is None or close <= hit):  # near the target first: simulate from there
            self.kinematic_steps += close
            w.skip(close)
            motion.restore(states[close - 1] if close else start)
            self.go_dynamic(motion)
            return self._dynamic(n - close, motion)
        if hit is not None:
            self.kinematic_steps += hit + 1
            w.skip(hit + 1)
            w.robot.set_joints(Q[hit])
            w.ride()
            return False
        self._clear_at = Q[-1].copy()
        self.kinematic_steps += n
        w.skip(n)
        w.robot.set_joints(motion.q)
        w.ride()
        return True

    def _dynamic(self, n: int, motion: PathFollower) -> bool:
        w = self.world
        for _ in range(n):
            motion.step(PHYSICS_DT)
            w.step(1)
            self.dynamic_steps += 1
            if w.unwanted_contact(self.gripper_links):
                return False
        return True

    def go_dynamic(self, motion: PathFollower | None = None) -> None:
        """Full dynamics from here on: the bodies start where kinematic transport had them,
        the arm at the command and with its velocity."""
        if self.dynamic:
            return
        w = self.world
        if motion is not None:
            w.robot.set_joints(motion.q, motion.qd)
            w.robot.command_joints(motion.q, velocity=motion.qd)
        w.ride()
        self.dynamic = True

    def at_frame(self, motion: PathFollower, grasping: bool = False) -> None:
        """At a frame, dynamic: hand back to kinematic transport if the arm is clear of the
        target and the target still rides its pose."""
        if not self.dynamic or grasping:
            return
        w = self.world
        self._near_box(w.time)
        q = w.robot.joint_positions()
        if self.near.first_invalid(np.stack([q, motion.q])) is not None:
            return
        pos_err, rot_err = w.off_ride()
        if pos_err > RIDE_TOLERANCE[0] or rot_err > RIDE_TOLERANCE[1]:
            return
        self.dynamic = False
        self._clear_at = None
        w.robot.set_joints(motion.q)
        w.ride()

    # ------------------------------------------------------------------ the target's neighbourhood

    def _near_box(self, t: float) -> None:
        pos, quat = self.world.riding_pose(t)
        centre = (float(pos[0]), float(pos[1]), float(pos[2]) + self._half_height)
        self.near.set_obstacles([Obstacle("box", centre, tuple(float(x) for x in quat), self._near_size)], defer=True)


__all__ = ["NEAR", "RIDE_TOLERANCE", "Transport"]
