"""The PyBullet world of one trial: robot, obstacles, conveyor and target.

The conveyor platform is a dynamic body held by a fixed constraint whose target follows the
trajectory, so it carries the target by friction as a real belt would (a reset pose would
teleport the platform from under it). Time advances only through `step`/`advance`, in fixed
physics steps; `advance` keeps the fractional remainder so that the world's clock is exactly the
sum of the times asked for, to within one step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from ..geometry import quat_to_matrix, yaw_quat
from ..scenario.format import Trial
from ..scenario.objects import object_by_name
from ..scenario.setups import CONVEYOR_TOP
from ..scenario.trajectory import Trajectory
from .bodies import create_conveyor, create_object, create_obstacle, frame_pose, local_frame, reset_frame_pose
from .robot import Robot

PHYSICS_DT = 1.0 / 240.0
GRAVITY = 9.81
CONVEYOR_FORCE = 2000.0  # N: the belt does not yield to the target or to a pushing arm
KNOCKED_TILT = math.radians(45.0)  # target tilted beyond this is knocked over
FALLEN_DROP = 0.03  # m below the platform top: the target fell off the conveyor


@dataclass(frozen=True)
class Contact:
    body_a: int
    link_a: int
    body_b: int
    link_b: int
    distance: float


@dataclass
class WorldBase:
    """The part of every world that no trial changes: a DIRECT client with gravity, the time
    step, the ground and the robot, built exactly as :class:`World` begins. A worker builds
    one and forks its episodes, which each finish it into their trial's world (saving the
    connection and the URDF load); the base is used up by the world built on it."""

    client: int
    ground: int
    robot: Robot

    @classmethod
    def build(cls, client: int | None = None, detailed_visuals: bool = False) -> WorldBase:
        c = p.connect(p.DIRECT) if client is None else client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        p.setTimeStep(PHYSICS_DT, physicsClientId=c)
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        ground = p.createMultiBody(0, plane, physicsClientId=c)
        return cls(c, ground, Robot(c, detailed_visuals=detailed_visuals))


class World:
    """Builds a trial in a PyBullet client (a new DIRECT one unless given) and steps it.

    ``base``: a fresh :class:`WorldBase` to finish instead of building one (the world then
    owns its client); the result is the same world, call for call.
    """

    def __init__(self, trial: Trial, client: int | None = None, detailed_visuals: bool = False,
                 base: WorldBase | None = None):
        self.trial = trial
        if base is not None and client is not None:
            raise ValueError("give a client or a base, not both")
        self.owns_client = client is None
        if base is None:
            base = WorldBase.build(client, detailed_visuals)
        self.client = c = base.client
        self.ground, self.robot = base.ground, base.robot
        self.robot.set_joints(trial.robot_start)
        self.obstacles = tuple(create_obstacle(c, o) for o in trial.obstacles)
        self.trajectory = Trajectory(trial.trajectory, CONVEYOR_TOP)
        pos, quat = self.trajectory.pose(0.0)
        heading = float(self.trajectory.heading(0.0))
        self.conveyor = create_conveyor(c, tuple(pos), heading)  # frame: centre of its top face
        p.setCollisionFilterPair(self.conveyor, self.ground, -1, -1, 0, physicsClientId=c)  # no drag from the floor
        self._belt = p.createConstraint(
            self.conveyor, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], pos.tolist(), childFrameOrientation=quat, physicsClientId=c
        )
        p.changeConstraint(self._belt, pos.tolist(), quat, maxForce=CONVEYOR_FORCE, physicsClientId=c)
        self.object_spec = object_by_name(trial.object)
        self.target = create_object(c, self.object_spec, (float(pos[0]), float(pos[1]), CONVEYOR_TOP), yaw_quat(heading + trial.object_yaw))
        # Asked once: it never changes, and the target's pose is read several times a physics step.
        self._target_local = local_frame(c, self.target)
        v0 = list(self.trajectory.velocity(0.0))
        for body in (self.conveyor, self.target):
            p.resetBaseVelocity(body, v0, [0, 0, 0], physicsClientId=c)
        self.time = 0.0
        self._remainder = 0.0
        self.steps = 0

    # ------------------------------------------------------------ time

    def step(self, n: int = 1) -> None:
        """n physics steps; the belt's target moves to the trajectory's pose at each new time."""
        c = self.client
        for _ in range(n):
            self.steps += 1
            self.time = self.steps * PHYSICS_DT
            pos, quat = self.trajectory.pose(self.time)
            p.changeConstraint(self._belt, pos.tolist(), quat, maxForce=CONVEYOR_FORCE, physicsClientId=c)
            p.stepSimulation(physicsClientId=c)

    def skip(self, n: int) -> None:
        """n steps of time in which nothing is simulated (kinematic transport: the target
        rides its trajectory exactly, the arm sits at its command); :meth:`ride` then puts the
        bodies where they are at the new time."""
        self.steps += n
        self.time = self.steps * PHYSICS_DT

    def riding_pose(self, t: float) -> tuple[np.ndarray, tuple[float, float, float, float]]:
        """The target's frame pose at time t when it rides the platform undisturbed, as it
        was placed at t = 0: on the platform's top, at the trial's yaw to the heading."""
        pos = self.trajectory.position(t)
        return pos, yaw_quat(float(self.trajectory.heading(t)) + self.trial.object_yaw)

    def ride(self) -> None:
        """Put the platform and the target at their riding poses (and velocities) at the
        current time: where kinematic transport has them."""
        c, t, traj = self.client, self.time, self.trajectory
        pos, heading = traj.position(t), float(traj.heading(t))  # what pose(t) and riding_pose(t) give
        quat = yaw_quat(heading)
        v = list(traj.velocity(t))
        yaw_rate = (float(traj.heading(t + PHYSICS_DT)) - heading) / PHYSICS_DT
        p.resetBasePositionAndOrientation(self.conveyor, pos.tolist(), quat, physicsClientId=c)
        p.changeConstraint(self._belt, pos.tolist(), quat, maxForce=CONVEYOR_FORCE, physicsClientId=c)
        reset_frame_pose(c, self.target, pos.tolist(), yaw_quat(heading + self.trial.object_yaw), self._target_local)
        for body in (self.conveyor, self.target):
            p.resetBaseVelocity(body, v, [0.0, 0.0, yaw_rate], physicsClientId=c)

    def off_ride(self) -> tuple[float, float]:
        """How far the target is from its riding pose: (position error m, rotation error rad)."""
        pos, quat = self.target_pose()
        rpos, rquat = self.riding_pose(self.time)
        R = quat_to_matrix(quat).T @ quat_to_matrix(np.asarray(rquat))
        angle = float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
        return float(np.linalg.norm(pos - rpos)), angle

    def advance(self, seconds: float, before_step=None) -> bool:
        """Moves the world on by `seconds` (whole steps, carrying the remainder).

        `before_step(world)` runs before each step (to command the arm, check contacts); when
        it returns True the advance stops there, the remainder is dropped, and so does this.
        Returns whether it was stopped early.
        """
        if seconds < 0 or not math.isfinite(seconds):
            raise ValueError(f"cannot advance the world by {seconds} s")
        total = self._remainder + seconds
        n = int(math.floor(total / PHYSICS_DT + 1e-9))
        self._remainder = total - n * PHYSICS_DT
        if before_step is None:
            self.step(n)
            return False
        for _ in range(n):
            if before_step(self):
                self._remainder = 0.0
                return True
            self.step(1)
        return False

    # ------------------------------------------------------------ state

    def target_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Pose of the target's own frame (bottom centre), not of its centre of mass."""
        pos, quat = frame_pose(self.client, self.target, self._target_local)
        return np.array(pos), np.array(quat)

    def target_velocity(self) -> np.ndarray:
        return np.array(p.getBaseVelocity(self.target, physicsClientId=self.client)[0])

    def target_tilt(self) -> float:
        """Angle (rad) between the target's up axis and the world's."""
        _, quat = self.target_pose()
        return float(np.arccos(np.clip(quat_to_matrix(quat)[2, 2], -1.0, 1.0)))

    def target_height(self) -> float:
        """Height of the target's frame (its bottom face) above the conveyor top."""
        return float(self.target_pose()[0][2] - CONVEYOR_TOP)

    def target_knocked_over(self) -> bool:
        """Tilted past 45 degrees, or fallen below the platform."""
        return self.target_tilt() > KNOCKED_TILT or self.target_height() < -FALLEN_DROP

    # ------------------------------------------------------------ contacts

    def _contacts(self, a: int, b: int, margin: float = 0.0) -> list[Contact]:
        if margin > 0:
            pts = p.getClosestPoints(a, b, margin, physicsClientId=self.client)
        else:
            pts = p.getContactPoints(a, b, physicsClientId=self.client)
        return [Contact(q[1], q[3], q[2], q[4], q[8]) for q in pts]

    def robot_obstacle_contacts(self, margin: float = 0.0) -> list[Contact]:
        """Contacts of any arm or gripper link with any obstacle (after the last step, or
        within `margin` m by a distance query)."""
        return [c for o in self.obstacles for c in self._contacts(self.robot.body, o, margin)]

    def unwanted_contact(self, allowed_target_links) -> bool:
        """After a step: does any robot link penetrate an obstacle, or a robot link other than
        ``allowed_target_links`` (the gripper's) touch the target? Contacts within the margin
        but not touching do not count."""
        for c in p.getContactPoints(bodyA=self.robot.body, physicsClientId=self.client):
            if c[8] >= 0.0:
                continue
            if c[2] in self.obstacles or (c[2] == self.target and c[3] not in allowed_target_links):
                return True
        return False

    def robot_target_contacts(self) -> list[Contact]:
        return self._contacts(self.robot.body, self.target)

    def initial_collisions(self) -> list[Contact]:
        """Contacts present before anything moves: robot vs obstacles, ground, conveyor and
        target; target vs obstacles. A valid trial has none."""
        p.performCollisionDetection(physicsClientId=self.client)
        out = self.robot_obstacle_contacts()
        for b in (self.target, self.conveyor):
            out += self._contacts(self.robot.body, b)
        out += [c for c in self._contacts(self.robot.body, self.ground) if c.link_a > 0]  # base link sits on it
        out += [c for o in self.obstacles for c in self._contacts(self.target, o)]
        return [c for c in out if c.distance < -1e-3]

    # ------------------------------------------------------------ the grasp's tests and moves
    # (raw PyBullet queries, called step by step while grasping: dgbench.pipeline.grasping)

    def held(self) -> bool:
        """The target is held: both pads touch it, or at least two robot links do."""
        robot = self.robot
        pads = robot.gripper.pad_links
        touching = {c[3] for c in p.getContactPoints(bodyA=robot.body, bodyB=self.target, physicsClientId=self.client)}
        return all(pad in touching for pad in pads) or len(touching) >= 2

    def finger_forces(self) -> tuple[float, float]:
        """Total normal force (N) of the left and of the right finger (every link of each) on the
        target, after the last step."""
        robot = self.robot
        left_links, right_links = robot.gripper.finger_links
        left = right = 0.0
        for c in p.getContactPoints(bodyA=robot.body, bodyB=self.target, physicsClientId=self.client):
            if c[3] in left_links:
                left += c[9]
            elif c[3] in right_links:
                right += c[9]
        return left, right

    def robot_touches_target(self) -> bool:
        """Any robot link in contact with the target after the last step."""
        return bool(p.getContactPoints(bodyA=self.robot.body, bodyB=self.target, physicsClientId=self.client))

    def set_solver_iterations(self, n: int) -> None:
        p.setPhysicsEngineParameter(numSolverIterations=n, physicsClientId=self.client)

    def target_in_tcp_frame(self) -> tuple:
        """The target's base (inertial) pose in the TCP link's inertial frame."""
        c, robot = self.client, self.robot
        ls = p.getLinkState(robot.body, robot.gripper.tcp_link, computeForwardKinematics=True, physicsClientId=c)
        pos, orn = p.getBasePositionAndOrientation(self.target, physicsClientId=c)
        inv = p.invertTransform(ls[0], ls[1])
        return p.multiplyTransforms(*inv, pos, orn)

    def carry_target(self, in_tcp: tuple) -> None:
        """Put the target at pose `in_tcp` (`target_in_tcp_frame`) in the TCP link's frame, as it
        stands now, and update the contacts (no step)."""
        c, robot = self.client, self.robot
        rel_pos, rel_orn = in_tcp
        ls = p.getLinkState(robot.body, robot.gripper.tcp_link, computeForwardKinematics=True, physicsClientId=c)
        pos, orn = p.multiplyTransforms(ls[0], ls[1], rel_pos, rel_orn)
        p.resetBasePositionAndOrientation(self.target, pos, orn, physicsClientId=c)
        p.performCollisionDetection(physicsClientId=c)

    def close(self) -> None:
        if self.owns_client:
            p.disconnect(self.client)


class TargetFrame:
    """`World.target_height` and `World.target_knocked_over` with one query a call."""

    def __init__(self, world: World):
        self.world = world
        local_pos, local_orn = p.getDynamicsInfo(world.target, -1, physicsClientId=world.client)[3:5]
        self.inv = p.invertTransform(local_pos, local_orn)
        self.cos_knocked = math.cos(KNOCKED_TILT)

    def pose(self):
        pos, orn = p.getBasePositionAndOrientation(self.world.target, physicsClientId=self.world.client)
        return p.multiplyTransforms(pos, orn, *self.inv)

    def height(self) -> float:
        return self.pose()[0][2] - CONVEYOR_TOP

    def knocked_over(self) -> bool:
        pos, (x, y, z, w) = self.pose()
        up = 1.0 - 2.0 * (x * x + y * y) / (x * x + y * y + z * z + w * w)  # the frame's z axis . world z
        return up < self.cos_knocked or pos[2] - CONVEYOR_TOP < -FALLEN_DROP


class SolverIterations:
    """The solver's iteration count, set only when it changes."""

    def __init__(self, world: World):
        self.world, self.n = world, None

    def set(self, n: int) -> None:
        if n != self.n:
            self.world.set_solver_iterations(n)
            self.n = n
