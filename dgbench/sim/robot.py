"""The UR5 + Robotiq 2F-85 in one PyBullet client: loading, state, collision checks, control.

Collision checking resets the arm (no dynamics) and asks PyBullet's narrow phase only for
link pairs whose axis-aligned boxes overlap; it moves the robot, so planners should check in
a world of their own (or restore the state afterwards). The robot is loaded without
PyBullet's self-collision flag: the simulated dynamics then have no self contacts (the
gripper's unclosed linkage would fight itself), and self collision is checked explicitly
here, between the link pairs that can touch.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from dgbench.sim.assets import robot_urdf, suppress_stdout
from dgbench.sim.gripper import Gripper

ARM_JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
# UR5 datasheet: 180 deg/s on every joint. UR publishes no joint acceleration limit (the
# controller accepts far more than URScript's default 1.4 rad/s^2); we use 2 pi rad/s^2,
# full speed in 0.5 s, typical of fast pick-and-place programs.
MAX_JOINT_VELOCITY = math.radians(180.0)
MAX_JOINT_ACCELERATION = 2.0 * math.pi
# Joint torques used by the position motors: the URDF effort limits (N m).
JOINT_EFFORT = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)

# Rigid groups, base to tip; the gripper counts as one (its linkage never hits itself).
_GROUPS = (
    "base_link",
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
    "gripper",
)
# Non-adjacent group pairs never checked for self collision: over 1500 uniform random
# configurations their closest distance stayed above 1.1 cm (the wrist links keep fixed
# distances up to rotations of nearly round shapes).
_NEVER_COLLIDE = frozenset({("wrist_1_link", "wrist_3_link"), ("wrist_1_link", "gripper"), ("wrist_2_link", "gripper")})
# Links fixed to the ground are not checked against it or against obstacles.
_GROUNDED = ("base_link", "shoulder_link")


@dataclass(frozen=True)
class CollisionModel:
    """Precomputed index arrays for :meth:`Robot.in_collision`."""

    link_list: tuple[int, ...]  # link indices with a collision shape, -1 = base
    self_a: np.ndarray  # (P,) positions in ``link_list``: pairs tested for self collision
    self_b: np.ndarray
    obstacle_links: np.ndarray  # positions in ``link_list`` tested against obstacles
    ground_links: np.ndarray  # positions in ``link_list`` tested against z = 0
    hulls: tuple[np.ndarray, ...]  # per ground link: collision vertices in its COM frame


class Robot:
    """The UR5 with its gripper, fixed at the origin of ``client``'s world."""

    def __init__(self, client: int, detailed_visuals: bool = False) -> None:
        self.client = client
        with suppress_stdout():
            self.body = p.loadURDF(
                str(robot_urdf(detailed_visuals)),
                [0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
                useFixedBase=True,
                flags=p.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=client,
            )
        names: dict[str, int] = {p.getBodyInfo(self.body, physicsClientId=client)[0].decode(): -1}
        joints: dict[str, int] = {}
        for j in range(p.getNumJoints(self.body, physicsClientId=client)):
            info = p.getJointInfo(self.body, j, physicsClientId=client)
            joints[info[1].decode()] = j
            names[info[12].decode()] = j
        self.link_ids: dict[str, int] = names
        self.arm_joints: tuple[int, ...] = tuple(joints[n] for n in ARM_JOINTS)
        self.tcp_link = names["tcp"]
        self.tool0_link = names["tool0"]
        self.gripper = Gripper(client, self.body)
        self._collision = self._collision_model()
        self._arm_list = list(self.arm_joints)
        self._pair_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    # ------------------------------------------------------------------ state

    def set_joints(self, q, velocity=None) -> None:
        """Teleport the arm to ``q`` (at rest unless ``velocity`` is given): for collision
        checks, start states and kinematic transport."""
        # Lists, not tuples: resetJointStatesMultiDof segfaults on nested tuples (3.2.7).
        positions = [[x] for x in np.asarray(q, dtype=float).tolist()]
        velocities = [[0.0]] * 6 if velocity is None else [[x] for x in np.asarray(velocity, dtype=float).tolist()]
        p.resetJointStatesMultiDof(self.body, self._arm_list, positions, velocities, physicsClientId=self.client)

    def joint_positions(self) -> np.ndarray:
        states = p.getJointStates(self.body, self._arm_list, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def joint_velocities(self) -> np.ndarray:
        states = p.getJointStates(self.body, self._arm_list, physicsClientId=self.client)
        return np.array([s[1] for s in states])

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position and (x, y, z, w) quaternion of the ``tcp`` frame."""
        s = p.getLinkState(self.body, self.tcp_link, computeForwardKinematics=True, physicsClientId=self.client)
        return np.array(s[4]), np.array(s[5])

    # ------------------------------------------------------------------ control

    def command_joints(self, q, max_velocity: float | None = None, velocity=None) -> None:
        """Position-control the arm towards ``q`` (takes effect as the simulation steps).

        ``max_velocity`` caps each joint's speed (default: the UR5's 180 deg/s);
        ``velocity`` is an optional feed-forward joint velocity from a trajectory.
        """
        vmax = MAX_JOINT_VELOCITY if max_velocity is None else min(max_velocity, MAX_JOINT_VELOCITY)
        for i, joint in enumerate(self.arm_joints):
            p.setJointMotorControl2(
                self.body,
                joint,
                p.POSITION_CONTROL,
                targetPosition=float(q[i]),
                targetVelocity=0.0 if velocity is None else float(velocity[i]),
                force=JOINT_EFFORT[i],
                maxVelocity=vmax,
                physicsClientId=self.client,
            )

    # ------------------------------------------------------------------ collisions

    def in_collision(self, q, obstacle_ids=(), check_self: bool = True, check_ground: bool = True) -> bool:
        """Whether the arm at ``q`` touches an obstacle, itself, or goes below z = 0.

        Resets the arm to ``q`` (the gripper keeps its opening). Obstacles are body ids
        (leave out an object held in the gripper); the base and shoulder, fixed to the
        ground, are not tested against them, so the ground plane may be passed too. Only
        pairs whose AABBs overlap reach PyBullet's narrow phase (getClosestPoints at
        distance 0), obstacles first.
        """
        self.set_joints(q)
        cm = self._collision
        client, body = self.client, self.body
        boxes = [p.getAABB(body, link, physicsClientId=client) for link in cm.link_list]
        n_links = len(boxes)
        obstacles = list(obstacle_ids)
        for obstacle in obstacles:  # articulated obstacles get an infinite box
            if p.getNumJoints(obstacle, physicsClientId=client):
                boxes.append(((-np.inf,) * 3, (np.inf,) * 3))
            else:
                boxes.append(p.getAABB(obstacle, physicsClientId=client))
        aabb = np.fromiter(itertools.chain.from_iterable(itertools.chain.from_iterable(boxes)), float, 6 * len(boxes)).reshape(-1, 2, 3)
        lo, hi = aabb[:, 0], aabb[:, 1]

        if check_ground:
            for k in np.flatnonzero(lo[cm.ground_links, 2] < 0.0):
                if self._lowest_point(cm.link_list[cm.ground_links[k]], cm.hulls[k]) < 0.0:
                    return True

        if obstacles:
            a, b = self._obstacle_pairs(len(obstacles))
            near = ((lo[a] <= hi[b]) & (lo[b] <= hi[a])).all(axis=1)
            for i in np.flatnonzero(near):
                if p.getClosestPoints(
                    body, obstacles[b[i] - n_links], 0.0, linkIndexA=cm.link_list[a[i]], physicsClientId=client
                ):
                    return True

        if check_self:
            a, b = cm.self_a, cm.self_b
            near = ((lo[a] <= hi[b]) & (lo[b] <= hi[a])).all(axis=1)
            for i in np.flatnonzero(near):
                if p.getClosestPoints(
                    body, body, 0.0, linkIndexA=cm.link_list[a[i]], linkIndexB=cm.link_list[b[i]], physicsClientId=client
                ):
                    return True
        return False

    def in_collision_subset(self, q, obstacle_ids=(), obstacle_pairs=(), self_pairs=(), ground=(), reset=True) -> bool:
        """:meth:`in_collision` restricted to some of its tests, each made exactly as there.

        ``obstacle_pairs``: (position in :attr:`collision_model`'s ``link_list``, index into
        ``obstacle_ids``); ``self_pairs``: indices of the model's self pairs; ``ground``:
        indices into its ground links. ``in_collision`` answers whether any of its tests
        finds a contact, so this gives its answer whenever the tests left out find none
        (a broad phase that certifies them free). Resets the arm to ``q``; ``reset=False``
        when the arm is already there (the previous call had the same ``q``).
        """
        if reset:
            self.set_joints(q)
        cm = self._collision
        client, body = self.client, self.body
        boxes: dict[int, tuple] = {}

        def link_box(k: int) -> tuple:
            box = boxes.get(k)
            if box is None:
                box = boxes[k] = p.getAABB(body, cm.link_list[k], physicsClientId=client)
            return box

        for g in ground:
            k = cm.ground_links[g]
            if link_box(k)[0][2] < 0.0 and self._lowest_point(cm.link_list[k], cm.hulls[g]) < 0.0:
                return True
        obstacle_boxes: dict[int, tuple] = {}
        for k, j in obstacle_pairs:
            obstacle = obstacle_ids[j]
            box_b = obstacle_boxes.get(j)
            if box_b is None:
                if p.getNumJoints(obstacle, physicsClientId=client):
                    box_b = ((-np.inf,) * 3, (np.inf,) * 3)
                else:
                    box_b = p.getAABB(obstacle, physicsClientId=client)
                obstacle_boxes[j] = box_b
            if _overlap(link_box(k), box_b) and p.getClosestPoints(
                body, obstacle, 0.0, linkIndexA=cm.link_list[k], physicsClientId=client
            ):
                return True
        for i in self_pairs:
            a, b = cm.self_a[i], cm.self_b[i]
            if _overlap(link_box(a), link_box(b)) and p.getClosestPoints(
                body, body, 0.0, linkIndexA=cm.link_list[a], linkIndexB=cm.link_list[b], physicsClientId=client
            ):
                return True
        return False

    @property
    def collision_model(self) -> CollisionModel:
        return self._collision

    def collision_geometry(self) -> tuple[tuple[str, np.ndarray, np.ndarray, bool], ...]:
        """Per link of :attr:`collision_model`: (carrier frame, pose, collision vertices, mesh).

        The vertices are those of the ground test (PyBullet's convex hull points, in the
        link's inertial frame); the pose (4, 4) is that frame's in the carrier's URDF frame:
        the link itself for the base and the arm, ``tool0`` for the gripper's links, rigid
        at the gripper's current opening. Read from PyBullet at the current joint state.
        ``mesh``: whether PyBullet collides the link as a mesh (any of its shapes is one)
        rather than as boxes, which decides the exact tests the broad phase may use for it.
        """
        client, body = self.client, self.body
        names = {i: n for n, i in self.link_ids.items()}

        def frame(link: int, inertial: bool) -> np.ndarray:
            if link == -1:
                pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=client)
                T = _pose_matrix(pos, orn)
                if not inertial:  # the base's URDF frame: undo its inertial offset
                    info = p.getDynamicsInfo(body, -1, physicsClientId=client)
                    T = T @ np.linalg.inv(_pose_matrix(info[3], info[4]))
                return T
            s = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
            return _pose_matrix(*(s[0:2] if inertial else s[4:6]))

        out = []
        for link in self._collision.link_list:
            carrier = "tool0" if names[link].startswith("robotiq_") else names[link]
            pose = np.linalg.inv(frame(self.link_ids[carrier], False)) @ frame(link, True)
            out.append((carrier, pose, _collision_vertices(client, body, link), _collision_is_mesh(client, body, link)))
        return tuple(out)

    def _obstacle_pairs(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(link, obstacle) position pairs for n obstacles, obstacles after the links."""
        pairs = self._pair_cache.get(n)
        if pairs is None:
            links = self._collision.obstacle_links
            a = np.repeat(links, n)
            b = np.tile(np.arange(n), len(links)) + len(self._collision.link_list)
            pairs = self._pair_cache[n] = (a, b)
        return pairs

    def _lowest_point(self, link: int, hull: np.ndarray) -> float:
        s = p.getLinkState(self.body, link, physicsClientId=self.client)
        row = np.array(p.getMatrixFromQuaternion(s[1]))[6:9]  # world z row of the COM frame
        return float(s[0][2] + (hull @ row).min())

    def _collision_model(self) -> CollisionModel:
        client, body = self.client, self.body
        index_to_name = {i: n for n, i in self.link_ids.items()}
        links = [i for i in sorted(index_to_name) if p.getCollisionShapeData(body, i, physicsClientId=client)]
        group = [_group_of(index_to_name[i]) for i in links]
        order = {g: k for k, g in enumerate(_GROUPS)}
        pairs = []
        for (ia, ga), (ib, gb) in itertools.combinations(enumerate(group), 2):
            if abs(order[ga] - order[gb]) <= 1 or tuple(sorted((ga, gb), key=order.get)) in _NEVER_COLLIDE:
                continue
            pairs.append((ia, ib))
        moving = np.array([k for k, g in enumerate(group) if g not in _GROUNDED])
        pairs_arr = np.array(pairs, dtype=int).reshape(-1, 2)
        return CollisionModel(
            link_list=tuple(links),
            self_a=pairs_arr[:, 0].copy(),
            self_b=pairs_arr[:, 1].copy(),
            obstacle_links=moving,
            ground_links=moving,
            hulls=tuple(_collision_vertices(client, body, links[k]) for k in moving),
        )


def _overlap(a: tuple, b: tuple) -> bool:
    """Whether AABBs (lo, hi) overlap: the comparisons of :meth:`Robot.in_collision`."""
    (lo_a, hi_a), (lo_b, hi_b) = a, b
    return all(lo_a[i] <= hi_b[i] and lo_b[i] <= hi_a[i] for i in range(3))


def _pose_matrix(position, orientation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    T[:3, 3] = position
    return T


def _group_of(link_name: str) -> str:
    if link_name.startswith("robotiq_"):
        return "gripper"
    if link_name not in _GROUPS:
        raise ValueError(f"link {link_name} has a collision shape but belongs to no group")
    return link_name


def _collision_is_mesh(client: int, body: int, link: int) -> bool:
    """Whether any of a link's collision shapes is a PyBullet mesh (the rest are boxes)."""
    return any(shape[2] == p.GEOM_MESH for shape in p.getCollisionShapeData(body, link, physicsClientId=client))


def _collision_vertices(client: int, body: int, link: int) -> np.ndarray:
    """Vertices of a link's collision shapes in its COM frame (PyBullet's convex hulls)."""
    points = []
    for index, shape in enumerate(p.getCollisionShapeData(body, link, physicsClientId=client)):
        geom, dims, pos, orn = shape[2], shape[3], shape[5], shape[6]
        if geom == p.GEOM_BOX:
            v = np.array(list(itertools.product(*[(-d / 2, d / 2) for d in dims[:3]])))
            R = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
            points.append(v @ R.T + np.asarray(pos))
        elif geom == p.GEOM_MESH:  # meshes and (converted) cylinders: hull vertices, COM frame
            _, v = p.getMeshData(body, link, collisionShapeIndex=index, physicsClientId=client)
            points.append(np.asarray(v))
        else:
            raise ValueError(f"unsupported collision geometry {geom} on link {link}")
    return np.concatenate(points)
