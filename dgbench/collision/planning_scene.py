"""The planner's model of the world: the robot and the *perceived* obstacles, in a client of its own.

Motion planning and agents' tools check collisions here, never in the simulated world: a
check teleports the arm, and what the planner knows is the perceived scene (noisy poses and
sizes), not the ground truth. Every configuration check is counted in :attr:`PlanningScene.checks`,
which the virtual clock charges (seconds per check from the cost model).

Updating the obstacles is cheap when only poses change: a body whose shape, size and
trapezoid width are exactly those of a new obstacle is moved (``resetBasePositionAndOrientation``,
about 1 us); any other obstacle gets a new body (about 0.13 ms). PyBullet never frees the
memory of a removed body or of its collision shape (about 3.5 kB each; ``removeCollisionShape``
refuses shapes that were ever used), so perception that resizes obstacles every iteration
would grow the process without bound; after :data:`COMPACT_AFTER` bodies created, the scene
resets its client and rebuilds the robot and the current obstacles (about 40 ms), which
returns that memory.

The ground is the plane z = 0 (``Robot.in_collision(check_ground=True)``); there is no
ground body, conveyor or target object here unless passed as obstacles.

A check first asks the broad phase's compiled certificates (:meth:`BroadPhase.within_residual`,
:meth:`BroadPhase.run_residual` for an edge's rows; :mod:`.sphere_kernel`: spheres, planes,
support planes and vertices of the links against the obstacles' boxes, the ground and each
other), which decide most configurations in a few microseconds; PyBullet makes only the tests
of ``Robot.in_collision`` that they could not certify (what the same call recorded;
``Robot.in_collision_subset``, obstacle pairs first), so the answer is the same boolean as
``in_collision``'s, and the count of checks is unchanged.
A check certified by the broad phase leaves the arm in PyBullet where it was: nothing reads
the scene's arm but the checks, which reset it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pybullet as p

from ..kinematics import JOINT_LOWER, JOINT_UPPER
from ..scenario.obstacle import Obstacle
from ..sim.bodies import create_obstacle
from ..sim.robot import Robot
from .broad_phase import BroadPhase, LinkShape

# Bodies created (since the last reset) after which the client is reset to return PyBullet's
# leaked memory: 2000 bodies are about 7 MB; a rebuild costs about 40 ms.
COMPACT_AFTER = 2000

# The compiled limit tests take the joint limits as [-upper, upper].
if not np.array_equal(JOINT_LOWER, -JOINT_UPPER):
    raise ImportError("the joint limits are no longer symmetric: the compiled limit tests assume [-upper, upper]")


@dataclass(frozen=True)
class ObstacleUpdate:
    """What :meth:`PlanningScene.set_obstacles` did."""

    moved: int  # existing bodies reused (pose reset, or unchanged)
    created: int
    removed: int
    compacted: bool = False  # the client was reset and everything rebuilt


def _key(obstacle: Obstacle) -> tuple:
    """Bodies are interchangeable when shape, size and trapezoid width are equal exactly."""
    return (obstacle.shape, tuple(float(s) for s in obstacle.size), float(obstacle.narrow_width))


class _Bodies:
    """Obstacle j's body on indexing (what ``Robot.in_collision_subset`` reads of its ids)."""

    __slots__ = ("_body",)

    def __init__(self, body) -> None:
        self._body = body

    def __getitem__(self, j: int) -> int:
        return self._body(j)


class PlanningScene:
    """A robot and the perceived obstacles in a PyBullet DIRECT client owned by the scene.

    ``client``: None (default) connects a new DIRECT client, disconnected by :meth:`close`.
    A given client must be an empty DIRECT client handed over to the scene entirely (the
    scene may reset it); it is not disconnected by :meth:`close`.
    """

    def __init__(self, client: int | None = None) -> None:
        if client is None:
            self.client = p.connect(p.DIRECT)
            self._owns_client = True
        else:
            info = p.getConnectionInfo(physicsClientId=client)
            if not info.get("isConnected") or info.get("connectionMethod") != p.DIRECT:
                raise ValueError(f"PlanningScene needs a connected DIRECT client, got {client} ({info})")
            if p.getNumBodies(physicsClientId=client):
                raise ValueError(f"PlanningScene needs an empty client of its own; client {client} has bodies")
            self.client = client
            self._owns_client = False
        self.checks = 0
        self.bodies_created = 0  # since the last compaction
        self._gripper_angle = 0.0
        self._obstacles: list[Obstacle] = []
        self._bodies: list[int | None] = []  # obstacle j's body, None until a test needs it
        self._spares: dict[tuple, list[tuple[int, Obstacle]]] = {}  # the last obstacles' bodies, by _key
        self._moved = self._created = 0  # since the last set_obstacles
        self.robot = Robot(self.client)
        self.broad_phase = self._broad_phase()

    # ------------------------------------------------------------------ obstacles

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        return tuple(self._obstacles)

    @property
    def obstacle_ids(self) -> tuple[int, ...]:
        """Body ids of the obstacles, in the order of the last :meth:`set_obstacles`."""
        return tuple(self._body(j) for j in range(len(self._obstacles)))

    def set_obstacles(self, obstacles: Sequence[Obstacle], defer: bool = False) -> ObstacleUpdate | None:
        """Make the scene's obstacles exactly ``obstacles`` (in this order).

        Existing bodies with the same shape, size and width are moved to the new poses;
        the others are created, and bodies left over are removed. ``defer``: give an obstacle
        its body only when a PyBullet test first needs that obstacle (returns None): the
        episode's perceived obstacles change size every iteration, most iterations' checks
        never reach PyBullet, and those that do test one or two obstacles of many. Bodies not
        reused stay as spares until the next call (a PyBullet test names its pair of bodies,
        so a spare changes no answer).
        """
        obstacles = list(obstacles)
        for o in obstacles:
            if min(o.size) <= 0.0:
                raise ValueError(f"obstacle size must be positive, got {o.size}")
        removed = self._remove_spares()
        for body, old in zip(self._bodies, self._obstacles):
            if body is not None:
                self._spares.setdefault(_key(old), []).append((body, old))
        for entries in self._spares.values():
            entries.reverse()  # pop() from the end reuses bodies in their old order
        self._obstacles, self._bodies = obstacles, [None] * len(obstacles)
        self._moved = self._created = 0
        self.broad_phase.set_obstacles(obstacles)
        if defer:
            if self.bodies_created >= COMPACT_AFTER:
                self._rebuild()
            return None
        for j in range(len(obstacles)):
            self._body(j)
        removed += self._remove_spares()
        compacted = self.bodies_created >= COMPACT_AFTER
        if compacted:
            self._rebuild()
        return ObstacleUpdate(moved=self._moved, created=self._created, removed=removed, compacted=compacted)

    def _body(self, j: int) -> int:
        """Obstacle j's body: its own, a spare of its shape and size moved to its pose, or a new one."""
        body = self._bodies[j]
        if body is None:
            o = self._obstacles[j]
            entries = self._spares.get(_key(o))
            if entries:
                body, old = entries.pop()
                if old.position != o.position or old.orientation != o.orientation:
                    p.resetBasePositionAndOrientation(body, list(o.position), list(o.orientation), physicsClientId=self.client)
                self._moved += 1
            else:
                body = create_obstacle(self.client, o, visual=False)
                self._created += 1
                self.bodies_created += 1
            self._bodies[j] = body
        return body

    def _remove_spares(self) -> int:
        removed = 0
        for entries in self._spares.values():
            for body, _ in entries:
                p.removeBody(body, physicsClientId=self.client)
                removed += 1
        self._spares = {}
        return removed

    def set_gripper_angle(self, angle: float) -> None:
        """Set the gripper's ``finger_joint`` (0 = open, the default) for the checks."""
        self._gripper_angle = float(angle)
        self.robot.gripper.reset_angle(self._gripper_angle)
        self.broad_phase = self._broad_phase()  # the fingers moved relative to tool0

    def _rebuild(self) -> None:
        """Reset the client (frees PyBullet's leaked memory) and rebuild robot and obstacles."""
        p.resetSimulation(physicsClientId=self.client)
        self.robot = Robot(self.client)
        if self._gripper_angle:
            self.robot.gripper.reset_angle(self._gripper_angle)
        self._bodies = [create_obstacle(self.client, o, visual=False) for o in self._obstacles]
        self._spares = {}
        self.bodies_created = 0
        self.broad_phase = self._broad_phase()

    def _broad_phase(self) -> BroadPhase:
        """The broad phase of the robot at the gripper's current opening, with the obstacles."""
        cm = self.robot.collision_model
        shapes = [LinkShape(*g) for g in self.robot.collision_geometry()]
        bp = BroadPhase(shapes, cm.self_a, cm.self_b, cm.obstacle_links, cm.ground_links)
        bp.set_obstacles(self._obstacles)
        return bp

    # ------------------------------------------------------------------ checks

    def is_valid(self, q) -> bool:
        """Whether ``q`` is inside the joint limits and collision free; counts one check.

        Collision free: no contact with the obstacles, no self collision, nothing below z = 0.
        """
        self.checks += 1
        q = np.asarray(q, dtype=float)
        if q.shape != (6,):
            raise ValueError(f"a configuration has shape (6,), got {q.shape}")
        return self._decided(q, self.broad_phase.within_residual(q, JOINT_UPPER))  # outside the limits: False

    def _decided(self, q: np.ndarray, verdict) -> bool:
        """Collision free, from the broad phase's verdict and PyBullet for what it left
        (obstacle pairs first: most contacts are with obstacles, and one decides)."""
        if verdict is True or verdict is False:
            return verdict
        robot, bodies = self.robot, _Bodies(self._body)  # the bodies of the pairs tested, made on demand
        reset = True
        if verdict.obstacle_pairs:
            if robot.in_collision_subset(q, bodies, verdict.obstacle_pairs, reset=reset):
                return False
            reset = False  # the arm is at q
        if verdict.self_pairs or verdict.ground:
            return not robot.in_collision_subset(q, bodies, (), verdict.self_pairs, verdict.ground, reset=reset)
        return True

    def check_run(self, qs: np.ndarray, limit: int) -> tuple[int, bool]:
        """Check the rows of ``qs`` (n, 6) in order, at most ``limit`` of them, stopping at the
        first invalid one; returns (checks made, all of them valid). Each row counts one check
        and gets :meth:`is_valid`'s answer; the compiled certificates take the rows in one
        call until one needs PyBullet."""
        qs = np.ascontiguousarray(qs, dtype=float).reshape(-1, 6)
        stop = min(len(qs), int(limit))
        bp, i = self.broad_phase, 0
        while i < stop:
            j, verdict = bp.run_residual(qs, i, stop, JOINT_UPPER)
            if j == stop:
                break
            self.checks += j + 1 - i
            if not self._decided(qs[j], verdict):
                return j + 1, False  # False here means invalid (limits or a contact)
            i = j + 1
        self.checks += stop - i
        return stop, True

    def first_invalid(self, qs) -> int | None:
        """Index of the first invalid row of ``qs`` (n, 6), or None; counts the checks made.

        Stops at the first invalid configuration, so the count is that index + 1 (or n).
        """
        qs = np.ascontiguousarray(qs, dtype=float).reshape(-1, 6)
        checked, ok = self.check_run(qs, len(qs))
        return None if ok else checked - 1

    # ------------------------------------------------------------------ lifetime

    def close(self) -> None:
        if self.client is None:
            return
        if self._owns_client:
            p.disconnect(physicsClientId=self.client)
        self.client = None  # type: ignore[assignment]

    def __enter__(self) -> PlanningScene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def warm_up() -> None:
    """Do once in a process what every planning scene would otherwise do first: fit the
    links' spheres (memoised) and load the compiled broad-phase tests that the checks call
    (about 1 s together). A worker calls this (through
    :func:`dgbench.pipeline.episode.warm_up`) before it forks its episodes, which then inherit
    both; a test loaded in a forked episode would be loaded again in the next."""
    with PlanningScene() as scene:
        scene.is_valid(np.zeros(6))
        scene.first_invalid(np.zeros((2, 6)))


__all__ = ["COMPACT_AFTER", "ObstacleUpdate", "PlanningScene", "warm_up"]
