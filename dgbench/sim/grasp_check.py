"""Checks a grasp in simulation, and measures the gripper for the geometric grasp filter.

`check_grasp` runs one trial in a fresh world (`resetSimulation`), so its result depends only
on its arguments, never on the checks before it: the object stands on a static conveyor
platform, a free-floating open 2F-85 comes in from the pre-grasp pose along the approach
axis, closes, lifts 10 cm and holds 1 s. It steps at the world's time step but with 200
solver iterations: at PyBullet's default 50 the 2F-85's gear-coupled linkage gives under the
pad force (see `sim.gripper`) and objects slip out of grasps a real gripper holds. Whatever
executes these grasps in the benchmark should use the same solver setting.

`measure_gripper` reads the same gripper model (collision hulls, pad frames) at a range of
finger angles and returns it as plain arrays (`dgbench.scenario.grasps.GripperModel`), so that the
numpy-only candidate generator sees exactly the geometry PyBullet simulates.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pybullet as p

from ..geometry import quat_to_matrix
from ..scenario.grasps import CELL, GRID_X, GRID_Y, Grasp, GripperModel
from ..scenario.objects import ObjectSpec
from ..scenario.setups import CONVEYOR_TOP
from .assets import TOOL0_TO_TCP, gripper_urdf, suppress_stdout
from .bodies import create_conveyor, create_object, frame_pose
from .gripper import CLOSED_ANGLE, DEFAULT_FORCE, Gripper
from .world import GRAVITY, PHYSICS_DT

_RAY_BATCH = 8192  # PyBullet caps one rayTestBatch at 16384 rays


@dataclass(frozen=True)
class CheckSettings:
    """The simulated grasp trial. Defaults are the benchmark's acceptance test."""

    pregrasp_offset: float = 0.06  # m behind the grasp along the approach axis
    approach_time: float = 0.5  # s from pre-grasp to grasp
    close_time: float = 1.0  # s allowed for closing (the full stroke takes 0.53 s)
    lift_height: float = 0.10  # m
    lift_time: float = 1.0  # s
    hold_time: float = 1.0  # s
    force: float = DEFAULT_FORCE  # N per pad
    min_lift: float = 0.03  # m the object must rise
    max_approach_shift: float = 0.005  # m the object may move before the fingers close
    max_width_error: float = 0.006  # m between the expected and the simulated closing width
    max_slip_deg: float = 15.0  # the object may turn this much in the hand while lifted
    timestep: float = PHYSICS_DT
    solver_iterations: int = 200  # the 2F-85 linkage is soft at the default 50 (see sim.gripper)


@dataclass(frozen=True)
class CheckResult:
    """What happened; `passed` is the verdict, `reason` the first failed criterion."""

    passed: bool
    reason: str
    lift: float  # m the object's frame rose between settling and the end of the hold
    approach_shift: float  # m the object moved while the gripper came in
    width: float  # m between the pads once closed on the object
    held: bool  # both pads within 1 mm of the object at the end
    slip_deg: float = 0.0  # rotation of the object relative to the gripper while lifted


@contextlib.contextmanager
def direct_client() -> Iterator[int]:
    """A fresh DIRECT PyBullet client, disconnected on exit."""
    client = p.connect(p.DIRECT)
    try:
        yield client
    finally:
        p.disconnect(client)


def check_grasp(client: int, spec: ObjectSpec, grasp: Grasp, settings: CheckSettings = CheckSettings()) -> CheckResult:
    """Run the grasp trial for `grasp` (in `spec`'s frame) in `client`, which it resets."""
    s = settings
    p.resetSimulation(physicsClientId=client)
    p.setGravity(0, 0, -GRAVITY, physicsClientId=client)
    p.setPhysicsEngineParameter(fixedTimeStep=s.timestep, numSolverIterations=s.solver_iterations, physicsClientId=client)
    ground = p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client), physicsClientId=client)
    platform = create_conveyor(client, (0.0, 0.0, CONVEYOR_TOP), 0.0)
    p.changeDynamics(platform, -1, mass=0.0, physicsClientId=client)  # static
    target = create_object(client, spec, (0.0, 0.0, CONVEYOR_TOP))
    _run(client, 0.2, s.timestep)  # settle
    start, _ = frame_pose(client, target)

    # The object stands upright and unrotated, so object-frame axes are world axes.
    tcp_grasp = np.array(start) + np.asarray(grasp.position)
    approach = grasp.approach
    tcp_quat = list(grasp.orientation)
    flange_offset = -TOOL0_TO_TCP * approach  # flange = tcp moved back along its own z

    def flange(tcp: np.ndarray) -> list[float]:
        return (tcp + flange_offset).tolist()

    pre = tcp_grasp - s.pregrasp_offset * approach
    with suppress_stdout():
        body = p.loadURDF(str(gripper_urdf()), flange(pre), tcp_quat, physicsClientId=client)
    gripper = Gripper(client, body)
    anchor = p.createConstraint(
        body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], flange(pre), childFrameOrientation=tcp_quat, physicsClientId=client
    )

    def drive(tcp: np.ndarray) -> None:
        p.changeConstraint(anchor, flange(tcp), tcp_quat, maxForce=500.0, physicsClientId=client)

    def result(passed: bool, reason: str, shift: float = 0.0, width: float = 0.0, held: bool = False, slip: float = 0.0):
        lift = frame_pose(client, target)[0][2] - start[2]
        return CheckResult(passed, reason, float(lift), float(shift), float(width), held, float(slip))

    def in_hand() -> np.ndarray:
        """Object orientation relative to the gripper base."""
        _, obj = frame_pose(client, target)
        _, hand = p.getBasePositionAndOrientation(body, physicsClientId=client)
        return quat_to_matrix(hand).T @ quat_to_matrix(obj)

    touched = False
    n = max(1, round(s.approach_time / s.timestep))
    for k in range(1, n + 1):
        drive(pre + (tcp_grasp - pre) * _smooth(k / n))
        p.stepSimulation(physicsClientId=client)
        touched |= _touches(client, body, (ground, platform))
    shift = float(np.linalg.norm(np.subtract(frame_pose(client, target)[0], start)))
    if touched:
        return result(False, "gripper hit the platform or ground while approaching", shift)
    if shift > s.max_approach_shift:
        return result(False, f"approach pushed the object by {shift * 1000:.1f} mm", shift)

    gripper.close(s.force)
    for _ in range(round(s.close_time / s.timestep)):
        p.stepSimulation(physicsClientId=client)
        touched |= _touches(client, body, (ground, platform))
    width = gripper.opening_width()
    if touched:
        return result(False, "gripper hit the platform or ground while closing", shift, width)
    if abs(width - grasp.width) > s.max_width_error:
        return result(False, f"closed at {width * 1000:.1f} mm, expected {grasp.width * 1000:.1f} mm", shift, width)

    grip = in_hand()
    n = max(1, round(s.lift_time / s.timestep))
    up = np.array([0.0, 0.0, s.lift_height])
    for k in range(1, n + 1):
        drive(tcp_grasp + up * _smooth(k / n))
        p.stepSimulation(physicsClientId=client)
    _run(client, s.hold_time, s.timestep)
    held = all(  # both pads on the object (1 mm: an instant's contact list can miss a touch)
        p.getClosestPoints(body, target, 0.001, linkIndexA=pad, physicsClientId=client) for pad in gripper.pad_links
    )
    lift = frame_pose(client, target)[0][2] - start[2]
    turn = grip.T @ in_hand()
    slip = float(np.degrees(np.arccos(np.clip((np.trace(turn) - 1) / 2, -1.0, 1.0))))
    if lift <= s.min_lift:
        return result(False, f"object rose only {lift * 1000:.1f} mm", shift, width, held, slip)
    if not held:
        return result(False, "object not between both pads at the end", shift, width, held, slip)
    if slip > s.max_slip_deg:
        return result(False, f"object turned {slip:.0f} deg in the hand", shift, width, held, slip)
    return result(True, "", shift, width, held, slip)


def measure_gripper(client: int, angle_step: float = 0.05) -> GripperModel:
    """The 2F-85's geometry in its TCP frame at finger angles 0, step, ..., closed.

    For each angle: the pad face distance, the pads' centre along the approach axis, the
    vertices of every link's collision shape, and a column map of the TCP x-y plane: the
    highest z (towards the object) of the gripper above each `CELL` square cell, found by
    casting rays down the approach axis onto PyBullet's own collision shapes. The `client`
    is reset.
    """
    p.resetSimulation(physicsClientId=client)
    with suppress_stdout():
        body = p.loadURDF(str(gripper_urdf()), physicsClientId=client)
    gripper = Gripper(client, body)
    angles = np.round(np.arange(0.0, CLOSED_ANGLE + 1e-9, angle_step), 6)
    widths, pad_z, pad_half, vertices, tops = [], [], [], [], []
    for q in angles:
        gripper.reset_angle(float(q))
        tcp = p.getLinkState(body, gripper.tcp_link, computeForwardKinematics=True, physicsClientId=client)
        origin, rot = np.array(tcp[4]), quat_to_matrix(tcp[5])
        shapes, pads = [], []
        for link in gripper.link_ids:
            for pts in _shape_points(client, body, link):
                local = (pts - origin) @ rot
                shapes.append(local)
                if link in gripper.pad_links:
                    pads.append(local)
        minus, plus = sorted(pads, key=lambda v: v[:, 0].mean())
        widths.append(plus[:, 0].min() - minus[:, 0].max())
        pad_z.append(np.mean([minus[:, 2].mean(), plus[:, 2].mean()]))
        pad_half.append(np.ptp(minus, axis=0)[1:] / 2)
        vertices.append(np.vstack(shapes))
        tops.append(_column_tops(client, origin, rot))
    return GripperModel(
        angles=angles,
        widths=np.array(widths),
        pad_centre_z=np.array(pad_z),
        pad_half=tuple(float(x) for x in np.mean(pad_half, axis=0)),
        vertices=np.array(vertices),
        column_tops=np.array(tops),
    )


# --------------------------------------------------------------------------- internals


def _smooth(u: float) -> float:
    """Smoothstep: starts and stops at rest, as an arm would, without jerking the grip."""
    return u * u * (3.0 - 2.0 * u)


def _run(client: int, seconds: float, dt: float) -> None:
    for _ in range(round(seconds / dt)):
        p.stepSimulation(physicsClientId=client)


def _touches(client: int, body: int, others: tuple[int, ...]) -> bool:
    return any(p.getContactPoints(body, o, physicsClientId=client) for o in others)


def _shape_points(client: int, body: int, link: int) -> list[np.ndarray]:
    """World-frame vertices of each collision shape of a link (box corners, hull vertices).

    PyBullet gives mesh vertices and shape frames relative to the link's inertial frame.
    """
    if link == -1:
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=client)
    else:
        pos, orn = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)[:2]
    out = []
    for i, shape in enumerate(p.getCollisionShapeData(body, link, physicsClientId=client)):
        geom, dims, local_pos, local_orn = shape[2], shape[3], shape[5], shape[6]
        if geom == p.GEOM_BOX:
            signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
            wpos, worn = p.multiplyTransforms(pos, orn, local_pos, local_orn)
            out.append(signs * np.asarray(dims) / 2 @ quat_to_matrix(worn).T + wpos)
        elif geom == p.GEOM_MESH:
            _, verts = p.getMeshData(body, link, collisionShapeIndex=i, physicsClientId=client)
            out.append(np.asarray(verts) @ quat_to_matrix(orn).T + np.asarray(pos))
        else:
            raise ValueError(f"unexpected collision shape type {geom} on gripper link {link}")
    return out


def _column_tops(client: int, origin: np.ndarray, rot: np.ndarray, reach: float = 0.3) -> np.ndarray:
    """Highest TCP z of the bodies in `client` over each cell of the TCP x-y grid (a ray
    through the cell centre, cast down the TCP z axis), grown by one cell sideways so that
    edges between ray lines count; -inf where nothing is hit. Only the gripper may be in
    the world."""
    xs = GRID_X[0] + CELL * (np.arange(GRID_X[2]) + 0.5)
    ys = GRID_Y[0] + CELL * (np.arange(GRID_Y[2]) + 0.5)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    local = np.c_[gx.ravel(), gy.ravel()]
    starts = origin + np.c_[local, np.full(len(local), reach)] @ rot.T
    ends = origin + np.c_[local, np.full(len(local), -reach)] @ rot.T
    heights = np.full(len(local), -np.inf)
    for i in range(0, len(local), _RAY_BATCH):
        hits = p.rayTestBatch(starts[i : i + _RAY_BATCH].tolist(), ends[i : i + _RAY_BATCH].tolist(), physicsClientId=client)
        hit = np.array([h[0] >= 0 for h in hits])
        fraction = np.array([h[2] for h in hits])
        heights[i : i + len(hits)] = np.where(hit, reach - 2 * reach * fraction, -np.inf)
    col = heights.reshape(gx.shape)
    grown = col.copy()
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            shifted = np.full_like(col, -np.inf)
            shifted[max(dx, 0) : col.shape[0] + min(dx, 0), max(dy, 0) : col.shape[1] + min(dy, 0)] = col[
                max(-dx, 0) : col.shape[0] + min(-dx, 0), max(-dy, 0) : col.shape[1] + min(-dy, 0)
            ]
            grown = np.maximum(grown, shifted)
    return grown
