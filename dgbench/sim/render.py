"""Headless pictures of a trial: PyBullet's software renderer plus the conveyor path drawn over it.

DIRECT clients cannot draw debug lines, so the path is projected with the camera's own
matrices and drawn with Pillow: red from start (green dot) to end, with an arrow for the
direction of motion.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p
from PIL import Image, ImageDraw

from ..scenario.format import Trial
from .world import World


def camera(world: World, width: int, height: int, distance: float = 2.3):
    """(view, projection) matrices of the picture's camera, fixed by the trial's path."""
    pts = world.trajectory.points
    centre = pts.mean(axis=0) / 2  # between the base and the path
    centre[2] = 0.1
    mid = pts[len(pts) // 2]
    # from high behind the robot, a little to the side: the arm in front, the path beyond it,
    # seen from above the shelves
    yaw = float(np.degrees(np.arctan2(mid[1], mid[0]))) - 90 - 20
    view = p.computeViewMatrixFromYawPitchRoll(centre.tolist(), distance, yaw, -62, 0, 2, physicsClientId=world.client)
    proj = p.computeProjectionMatrixFOV(50, width / height, 0.05, 10, physicsClientId=world.client)
    return view, proj


def project(points: np.ndarray, view, proj, width: int, height: int) -> np.ndarray:
    """World points (n, 3) to pixel coordinates (n, 2) of the camera (view, proj)."""
    v = np.array(view).reshape(4, 4).T  # PyBullet matrices are column-major
    pr = np.array(proj).reshape(4, 4).T
    h = np.column_stack([points, np.ones(len(points))]) @ (pr @ v).T
    ndc = h[:, :3] / h[:, 3:4]
    return np.column_stack([(ndc[:, 0] + 1) / 2 * width, (1 - ndc[:, 1]) / 2 * height])


ROBOT_RGBA = (0.78, 0.80, 0.84, 1.0)
GRIPPER_RGBA = (0.25, 0.25, 0.28, 1.0)
OBSTACLE_RGBA = (0.62, 0.48, 0.34, 1.0)


def paint(world: World) -> None:
    """Colours for a readable picture (the collision meshes carry none)."""
    c, body = world.client, world.robot.body
    gripper = set(world.robot.gripper.link_ids)
    for link in [-1] + list(range(p.getNumJoints(body, physicsClientId=c))):
        p.changeVisualShape(body, link, rgbaColor=GRIPPER_RGBA if link in gripper else ROBOT_RGBA, physicsClientId=c)
    for o in world.obstacles:
        p.changeVisualShape(o, -1, rgbaColor=OBSTACLE_RGBA, physicsClientId=c)


def snapshot(world: World, width: int, height: int, view, proj) -> Image.Image:
    """What the camera sees now (software renderer: works in DIRECT mode)."""
    _, _, rgb, _, _ = p.getCameraImage(
        width, height, view, proj, renderer=p.ER_TINY_RENDERER, lightDirection=[0.4, -0.3, 1.0],
        lightAmbientCoeff=0.6, lightDiffuseCoeff=0.5, lightSpecularCoeff=0.1, shadow=0, physicsClientId=world.client,
    )
    return Image.fromarray(np.asarray(rgb, dtype=np.uint8).reshape(height, width, 4)[:, :, :3])


def draw_conveyor_path(draw: ImageDraw.ImageDraw, world: World, view, proj, width: int, height: int,
                       line: int = 3) -> None:
    """The trajectory's path, red, with an arrow at its end and a green dot at its start."""
    path = world.trajectory.points[:: max(1, len(world.trajectory.points) // 400)]
    xy = project(path, view, proj, width, height)
    draw.line([tuple(q) for q in xy], fill=(220, 30, 30), width=line)
    a, b = xy[-8], xy[-1]
    d = (b - a) / (np.linalg.norm(b - a) + 1e-9)
    n = np.array([-d[1], d[0]])
    k = 4 * line
    draw.polygon([tuple(b + d * k), tuple(b + n * k * 0.6), tuple(b - n * k * 0.6)], fill=(220, 30, 30))
    s = xy[0]
    r = 2 * line
    draw.ellipse([s[0] - r, s[1] - r, s[0] + r, s[1] + r], fill=(30, 170, 60))


def render_world(world: World, width: int = 960, height: int = 720, title: str | None = None) -> Image.Image:
    paint(world)
    view, proj = camera(world, width, height)
    img = snapshot(world, width, height, view, proj)
    draw = ImageDraw.Draw(img)
    draw_conveyor_path(draw, world, view, proj, width, height)
    if title:
        draw.rectangle([0, 0, width, 26], fill=(255, 255, 255))
        draw.text((8, 7), title, fill=(0, 0, 0))
    return img


def render_trial(trial: Trial, out_png: Path, width: int = 960, height: int = 720, title: str | None = None) -> Path:
    """Builds the trial's world, renders its first instant and writes a PNG."""
    world = World(trial, detailed_visuals=True)
    try:
        img = render_world(world, width, height, title)
    finally:
        world.close()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    img.save(out_png, optimize=True)
    return out_png
