"""Keep-out zones for obstacle placement: the protected corridor around the conveyor path and the
column around the robot base (paper, Sec. "Experimental Setups").

The tests here are conservative: an obstacle is judged by the convex hull of its bounding box's
corners (a trapezoid by its own vertices), so an obstacle that passes is certainly outside the
zone, and one that fails may merely come close.
"""

from __future__ import annotations

import numpy as np

from ..geometry import box_corners, quat_to_matrix
from .obstacle import Obstacle

CORRIDOR_HALF_WIDTH = 0.10  # m: the corridor is 20 cm wide
CORRIDOR_HEIGHT = 0.30  # m above the ground
BASE_RADIUS = 0.15  # m: the UR5 base is 0.075 m in radius; the rest is margin
BASE_HEIGHT = 0.20  # m: the base and the shoulder motor below the shoulder axis


def obstacle_vertices(o: Obstacle) -> np.ndarray:
    """(8, 3) world vertices that enclose the obstacle (exact for boxes and trapezoids)."""
    if o.shape != "trapezoid":
        return box_corners(o.position, o.orientation, o.size)
    w, d, h = o.size
    n = o.narrow_width
    local = np.array(
        [[sx * (w if sy > 0 else n) / 2, sy * d / 2, sz * h / 2] for sy in (-1, 1) for sx in (-1, 1) for sz in (-1, 1)]
    )
    return np.asarray(o.position) + local @ quat_to_matrix(o.orientation).T


def _hull_2d(pts: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (monotone chain) of 2-d points."""
    pts = np.unique(np.round(pts, 12), axis=0)
    if len(pts) < 3:
        return pts

    def turn(o, a, b) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    def half(points):
        out: list[np.ndarray] = []
        for p in points:
            while len(out) >= 2 and turn(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def distance_to_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distances (n,) from 2-d points to a convex CCW polygon (0 inside)."""
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    ab = b - a  # (m, 2)
    ap = points[:, None, :] - a[None]  # (n, m, 2)
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-18), 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    d = np.linalg.norm(points[:, None, :] - closest, axis=-1).min(axis=1)
    if len(polygon) >= 3:
        cross = ab[None, :, 0] * ap[..., 1] - ab[None, :, 1] * ap[..., 0]
        d = np.where((cross >= 0).all(axis=1), 0.0, d)
    return d


def hits_corridor(o: Obstacle, path_xy: np.ndarray, half_width: float = CORRIDOR_HALF_WIDTH, height: float = CORRIDOR_HEIGHT) -> bool:
    """Whether the obstacle may enter the corridor: within `half_width` of the path, below `height`.

    `path_xy` samples the path; a caller that samples it coarsely widens `half_width` by the
    spacing so that the chords between samples are covered.
    """
    v = obstacle_vertices(o)
    if v[:, 2].min() >= height or v[:, 2].max() <= 0.0:
        return False
    poly = _hull_2d(v[:, :2])
    return bool(distance_to_polygon(np.asarray(path_xy)[:, :2], poly).min() < half_width)


def hits_base(o: Obstacle, radius: float = BASE_RADIUS, height: float = BASE_HEIGHT) -> bool:
    """Whether the obstacle may enter the column around the robot base."""
    v = obstacle_vertices(o)
    if v[:, 2].min() >= height:
        return False
    return bool(distance_to_polygon(np.zeros((1, 2)), _hull_2d(v[:, :2]))[0] < radius)
