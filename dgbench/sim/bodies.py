"""PyBullet bodies for the benchmark's objects, obstacles and conveyor platform.

Every function takes the PyBullet client explicitly. Pose conventions:

- An object's body frame is its `ObjectSpec` frame (origin at the centre of the bottom
  face). PyBullet reports and resets a body's *inertial* frame (its centre of mass), not
  this frame, so use `frame_pose` / `reset_frame_pose` to read or set object poses.
- The conveyor platform's frame is the centre of its top face and coincides with its
  inertial frame, so constraint pivots and `getBasePositionAndOrientation` refer to the
  point an object stands on: an object on the platform has the platform's pose.
- An obstacle's frame is the centre of its bounding box (as in `Obstacle`), mass 0.

Convex mesh parts are handed to PyBullet as OBJ files, because `createCollisionShapeArray`
accepts meshes only by file name. They are written once into the shared cache directory
(`assets.cache_dir()`), named by a hash of their vertices, with an atomic rename because
worker processes race.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pybullet as p

from ..geometry import yaw_quat
from ..scenario.objects import ObjectSpec, Part, convex_hull
from ..scenario.obstacle import Obstacle
from .assets import cache_dir, write_atomic

CONVEYOR_SIZE = (0.12, 0.12, 0.01)  # m, x y z of the platform box
CONVEYOR_MASS = 1.0  # kg: dynamic so a constraint can drive it and friction carries the object
CONVEYOR_FRICTION = 1.5  # high, so the object rides without sliding
CONVEYOR_RGBA = (0.25, 0.25, 0.3, 1.0)
OBSTACLE_RGBA = (0.55, 0.55, 0.58, 1.0)
# Torsional friction (m) of the objects' contacts. PyBullet reduces a contact patch to a few
# points, which alone cannot resist a twist about the contact normal, so an object held
# between two pads would pivot freely; a real patch a centimetre across resists about
# 2/3 mu r. Bullet combines it with the other body's lateral friction (x 0.5 for the pads).
OBJECT_SPINNING_FRICTION = 0.005

_OBJ_FORMAT = 1  # bump when the OBJ writer changes, so cached files are regenerated


def create_object(
    client: int,
    spec: ObjectSpec,
    position=(0.0, 0.0, 0.0),
    orientation=(0.0, 0.0, 0.0, 1.0),
) -> int:
    """A dynamic compound body for `spec`, its frame (bottom centre) at the given pose.

    Mass, centre of mass and inertia are the spec's (uniform density over the parts).
    """
    com, inertia = spec.mass_properties()
    col = p.createCollisionShapeArray(physicsClientId=client, **_shape_arrays(spec.parts, "collision"))
    vis = p.createVisualShapeArray(physicsClientId=client, **_shape_arrays(spec.parts, "visual"))
    body = p.createMultiBody(
        baseMass=spec.mass,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=list(position),
        baseOrientation=list(orientation),
        baseInertialFramePosition=com.tolist(),
        physicsClientId=client,
    )
    p.changeDynamics(
        body,
        -1,
        lateralFriction=spec.friction,
        spinningFriction=OBJECT_SPINNING_FRICTION,
        localInertiaDiagonal=np.diag(inertia).tolist(),
        collisionMargin=0.0,  # else convex hulls grow by PyBullet's 1 mm default margin
        physicsClientId=client,
    )
    return body


def create_obstacle(client: int, obstacle: Obstacle, visual: bool = True) -> int:
    """A static body (mass 0) for `obstacle`; trapezoids become a convex hull of 8 vertices.

    ``visual=False``: no visual shape, for the planning scenes' clients, which only answer
    contact queries and are never drawn (an episode creates bodies there every few
    iterations, and a trapezoid's visual costs a hull triangulation)."""
    sx, sy, sz = obstacle.size
    vis = -1
    if obstacle.shape == "box":
        geometry = {"shapeType": p.GEOM_BOX, "halfExtents": [sx / 2, sy / 2, sz / 2]}
        col = p.createCollisionShape(physicsClientId=client, **geometry)
        if visual:
            vis = p.createVisualShape(rgbaColor=OBSTACLE_RGBA, physicsClientId=client, **geometry)
    elif obstacle.shape == "cylinder":
        if not np.isclose(sx, sy):
            raise ValueError(f"cylinder obstacle must have size (2r, 2r, h), got {obstacle.size}")
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=sx / 2, height=sz, physicsClientId=client)
        if visual:
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=sx / 2, length=sz, rgbaColor=OBSTACLE_RGBA, physicsClientId=client)
    elif obstacle.shape == "trapezoid":
        verts = trapezoid_vertices(obstacle)
        col = p.createCollisionShape(p.GEOM_MESH, vertices=verts.tolist(), physicsClientId=client)
        if visual:
            vis = p.createVisualShape(
                p.GEOM_MESH,
                vertices=verts.tolist(),
                indices=convex_hull(verts)[2].ravel().tolist(),
                rgbaColor=OBSTACLE_RGBA,
                physicsClientId=client,
            )
    else:
        raise ValueError(f"unknown obstacle shape {obstacle.shape!r}")
    body = p.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=list(obstacle.position),
        baseOrientation=list(obstacle.orientation),
        physicsClientId=client,
    )
    if obstacle.shape == "trapezoid":  # exact hull, as for the objects' meshes
        p.changeDynamics(body, -1, collisionMargin=0.0, physicsClientId=client)
    return body


def trapezoid_vertices(obstacle: Obstacle) -> np.ndarray:
    """The 8 local vertices of a trapezoid obstacle (see `Obstacle`: wide side at +y)."""
    sx, sy, sz = obstacle.size
    if not 0.0 < obstacle.narrow_width <= sx:
        raise ValueError(f"trapezoid narrow_width {obstacle.narrow_width} must be in (0, {sx}]")
    return np.array(
        [
            [sgn * w / 2, y, z]
            for y, w in ((sy / 2, sx), (-sy / 2, obstacle.narrow_width))
            for sgn in (-1.0, 1.0)
            for z in (-sz / 2, sz / 2)
        ]
    )


def create_conveyor(client: int, position, yaw: float = 0.0) -> int:
    """The conveyor platform, the centre of its top face at `position`, rotated `yaw` rad.

    Its frame and inertial frame are both the top-face centre (see the module docstring).
    It is dynamic (mass `CONVEYOR_MASS`): drive it with a JOINT_FIXED constraint to the
    world. If it stands on a ground body, disable that pair's collisions, or the ground's
    friction drags it.
    """
    half = [s / 2 for s in CONVEYOR_SIZE]
    offset = [0.0, 0.0, -half[2]]
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, collisionFramePosition=offset, physicsClientId=client)
    vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=half, visualFramePosition=offset, rgbaColor=CONVEYOR_RGBA, physicsClientId=client
    )
    body = p.createMultiBody(
        baseMass=CONVEYOR_MASS,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=list(position),
        baseOrientation=list(yaw_quat(yaw)),
        physicsClientId=client,
    )
    x, y, z = CONVEYOR_SIZE
    m = CONVEYOR_MASS  # box inertia about the top-face centre (parallel axis along z)
    inertia = [m * (y * y + z * z) / 12 + m * z * z / 4, m * (x * x + z * z) / 12 + m * z * z / 4, m * (x * x + y * y) / 12]
    p.changeDynamics(body, -1, lateralFriction=CONVEYOR_FRICTION, localInertiaDiagonal=inertia, physicsClientId=client)
    return body


def local_frame(client: int, body: int) -> tuple[tuple, tuple]:
    """The body's base link frame in its inertial frame (PyBullet's base): fixed for a body,
    so a caller that reads a pose often may ask once and pass it to the two functions below."""
    return tuple(p.getDynamicsInfo(body, -1, physicsClientId=client)[3:5])


def frame_pose(client: int, body: int, local: tuple | None = None) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """World pose of a body's base *link* frame (for an object: its spec frame)."""
    pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=client)
    inv_pos, inv_orn = p.invertTransform(*(local or local_frame(client, body)))
    return p.multiplyTransforms(pos, orn, inv_pos, inv_orn)


def reset_frame_pose(client: int, body: int, position, orientation, local: tuple | None = None) -> None:
    """Teleport a body so that its base link frame has the given world pose."""
    pos, orn = p.multiplyTransforms(position, orientation, *(local or local_frame(client, body)))
    p.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=client)


# --------------------------------------------------------------------------- internals


def _shape_arrays(parts: tuple[Part, ...], kind: str) -> dict:
    """Keyword arguments of create{Collision,Visual}ShapeArray for the parts.

    Boxes and cylinders stay PyBullet primitives; all mesh parts go into one OBJ file, one
    `o` group per part, which PyBullet turns into one convex hull per group. (An array
    takes at most 16 entries, fewer than the mug's parts.)
    """
    entries = [part for part in parts if part.shape != "mesh"]
    meshes = tuple(part for part in parts if part.shape == "mesh")
    types, radii, halves, lengths, files, poses, colours = [], [], [], [], [], [], []
    for part in entries:
        if part.shape == "box":
            types.append(p.GEOM_BOX)
            radii.append(0.0)
            halves.append([s / 2 for s in part.size])
            lengths.append(0.0)
        else:
            types.append(p.GEOM_CYLINDER)
            radii.append(part.size[0] / 2)
            halves.append([0.0, 0.0, 0.0])
            lengths.append(part.size[2])
        files.append("")
        poses.append((list(part.position), list(part.orientation)))
        colours.append(list(part.rgba))
    if meshes:
        types.append(p.GEOM_MESH)
        radii.append(0.0)
        halves.append([0.0, 0.0, 0.0])
        lengths.append(0.0)
        files.append(str(_mesh_file(meshes)))
        poses.append(([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]))  # the file is in the object frame
        colours.append(list(meshes[0].rgba))
    prefix = "collision" if kind == "collision" else "visual"
    args = {
        "shapeTypes": types,
        "radii": radii,
        "halfExtents": halves,
        "lengths": lengths,
        "fileNames": files,
        "meshScales": [[1.0, 1.0, 1.0]] * len(types),
        f"{prefix}FramePositions": [pos for pos, _ in poses],
        f"{prefix}FrameOrientations": [orn for _, orn in poses],
    }
    if kind == "visual":
        args["rgbaColors"] = colours
    return args


def _mesh_file(parts: tuple[Part, ...]) -> Path:
    """The mesh parts, in the object frame, as one OBJ file in the cache (written once)."""
    posed = [np.asarray(part.vertices, dtype=float) @ part.rotation.T + part.position for part in parts]
    digest = hashlib.sha256(b"".join(v.tobytes() for v in posed) + bytes([_OBJ_FORMAT])).hexdigest()[:16]
    path = cache_dir() / f"parts-{digest}.obj"
    if path.is_file():
        return path
    lines, base = ["# generated by dgbench.sim.bodies"], 1
    for k, (part, verts) in enumerate(zip(parts, posed)):
        lines.append(f"o part{k}")
        lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in verts]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in part.mesh()[1]]
        base += len(verts)
    return write_atomic(path, "\n".join(lines) + "\n")


__all__ = [
    "CONVEYOR_FRICTION",
    "CONVEYOR_MASS",
    "CONVEYOR_SIZE",
    "create_conveyor",
    "create_object",
    "create_obstacle",
    "frame_pose",
    "reset_frame_pose",
    "trapezoid_vertices",
]
