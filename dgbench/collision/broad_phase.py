"""An exact, conservative broad phase for the planning scene's collision checks.

``Robot.in_collision`` costs about 100 us from Python (reset the joints, one AABB per link,
PyBullet's narrow phase for the pairs whose boxes overlap; the upper arm's box always
overlaps the base's, a 17 us narrow phase). This module describes the robot's links and the
scene's obstacles for the compiled certificates (:mod:`.sphere_kernel`), which decide most
configurations and, for the others, record which of the robot's tests could still find a
contact (:meth:`BroadPhase.residual`), so that the planning scene asks PyBullet only those:
the answer is the same boolean, since a test is left out only when it certainly finds
nothing. (The earlier numpy test of the same spheres and planes is the tests' reference:
``dgbench/calibration/broad_phase_numpy.py``.)

Geometry. PyBullet's shape of a robot link is the convex hull of its collision vertices (a
box for the pads) grown by the link's collision margin, 1 mm on every link. A link is
carried by a frame: its own URDF frame for the base and the six arm links, ``tool0`` for the
gripper's links (at a fixed opening the linkage is rigid; the planning scene rebuilds the
broad phase when the opening changes). All tests run in the frame S, the base frame turned
by q1 about z, whose heights and distances are the world's.

- Spheres: each hull is cut into a few convex pieces (:func:`enclosing_spheres`), each in a
  ball; radii grow by :data:`MARGIN`.
- Planes. Where joints make a link pass close to another, a plane separates them whose
  distance to each hull depends on one joint angle, and a table (:func:`_support_table`,
  4096 cells, exact upper bounds between cells) gives it. The upper arm, forearm and
  wrist_1 turn about y in S, so their lowest vertex depends on one angle: that gives the
  ground test and the plane of the base's top (the upper arm passes 8 to 13 mm above the
  base: no sphere could clear it). In wrist_1's frame the forearm turns about y (q4), the
  wrist_2 link about z (its extent along z is fixed) and wrist_3 and the gripper about
  wrist_2's y (q6): a plane z = const separates the forearm from them (the wrist_2 link
  passes about 12 mm from the forearm).

Margin. PyBullet's getClosestPoints at distance 0 reports a pair when the distance between
the margin-grown shapes is <= 0. The obstacles' margins lie inside their shapes (boxes and
cylinders: Bullet shrinks the core by the margin) or are 0 (trapezoid hulls). Measured on
every moving link against a box, a cylinder and a trapezoid, in random poses and directions,
at exact gaps of 0 to 10 mm: the reported distance was never below the exact gap minus
1.000 mm (the link's margin), and contacts were reported only for gaps under 1 mm (GJK's
distance comes from points on the shapes, so it can overestimate, not underestimate, beyond
the margins). PyBullet's link poses are single precision: they differ from the closed-form
chain by under 1e-6 m. So a link-obstacle pair touches only when closer than 1 mm, a
self pair when closer than 2 mm. ``MARGIN`` = 2 mm per link doubles that (1 mm to spare per
link, 1000 times the pose error); much more would lose the close self pairs above.

Certificates, per configuration (link frames from the arm's closed-form chain, `kinematics.chain`):

- ground: a table frame is above z = 0 when its table says so; another ground link when
  its spheres are (the ground is one more obstacle, a box under z = 0). Otherwise
  robot.py's test (the lowest collision vertex below 0) is made here on the same vertices:
  it decides unless that vertex is within :data:`GROUND_TOLERANCE` of 0. A link below the
  ground makes the configuration certainly invalid (robot.py's test is this arithmetic).
- obstacles: a (link, obstacle) pair is free when every sphere of the link is farther than
  its radius from the obstacle's box (exact sphere-box distance; the box of a cylinder or a
  trapezoid prism is its bounding box), from the :class:`~dgbench.scenario.obstacle.Obstacle`
  geometry. (Exact cylinder and prism distances, or boxes aligned with a prism's slanted
  sides, certified no more checks of the frozen scenes and cost 20 us a check.)
- self: a self-collision pair is free when its plane (if it has one) or its spheres (every
  sphere of one link farther from every sphere of the other than their radii) separate it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..kinematics import A3, D5, FRAMES, TOOL0_ORIGIN, _rpy_matrix
from ..scenario.obstacle import Obstacle
from . import sphere_kernel

MARGIN = 0.002  # m per link, added to every sphere radius and plane gap (module docstring)
GROUND_TOLERANCE = 1e-4  # m: a lowest vertex this close to z = 0 is left to PyBullet
# m: a link vertex this deep inside an obstacle is a contact PyBullet reports (its shapes are
# exact to 1e-6 m and report every overlap); 1 mm is 1000 times that
CERTAIN_DEPTH = 0.001
# m: separations the compiled certificates require. PyBullet reports a pair when its margin-grown
# shapes touch: 1 mm of link margin against an obstacle (whose margin lies inside it), 2 mm
# between two links; 0.5 mm more covers the float32 poses (1e-6 m) 500 times over.
# Measured for the kernel's GJK bound (exact hull distances on the kernel's own geometry: numpy
# forward kinematics, the links' PyBullet hull points) against getClosestPoints: 20,000 random
# placements each of a box, a cylinder and a trapezoid prism (create_obstacle, random sizes
# and orientations, every moving link, gripper openings 0 to 0.6) at exact gaps of 0 to 6 mm,
# 5,400 of them between 1 and 1.5 mm, and 11,200 self pairs and 2,100 box pairs of episode
# configurations near contact (2,100 self pairs between 2 and 2.5 mm): no contact was
# reported at an exact distance above 1 mm (obstacles; largest with a contact 0.9996 mm) or
# 2 mm (self pairs; largest 1.9988 mm), and PyBullet's distance was never below the exact one
# less those margins by more than 3.2 um (trapezoid prisms; boxes, cylinders and self pairs
# 0.05 um). The 0.5 mm bands are 150 times the worst departure.
CERTAIN_GAP = 0.0015
CERTAIN_SELF_GAP = 0.0025
# m: the separations GJK's bound (exact but for rounding) must exceed: the margins and a 0.1 mm
# band, 30 times the worst departure above and 100 times the float32 poses' error. Between the
# margins and the band's edge the measurements held 2,973 obstacle pairs (1 to 1.1 mm) and 341
# self pairs (2 to 2.1 mm), none of them a contact.
HULL_GAP = 0.0011
HULL_SELF_GAP = 0.0021
# m: the forearm and the wrist_2 or wrist_3 link, whose hulls come closer than this, touch in
# PyBullet (their margins, 1 mm each, are 2 mm). Measured on the kernel's geometry with GJK
# against getClosestPoints at distance 0, 10,700 arm self pairs of configurations near contact
# (episodes and frozen scenes): all 6,420 closer than 1.5 mm (all of them forearm-wrist_2 or
# forearm-wrist_3), 3,794 of them overlapping, were contacts, none farther than 2.0000 mm was,
# and PyBullet's distance exceeded the exact one less 2 mm by at most 2 um within 2.5 mm: the
# 0.5 mm band is 250 times that. Other pairs get no such certificate: the gripper's pads are
# boxes, whose margin lies inside, and PyBullet missed 3 of the gripper's 1,355 pairs closer
# than 1.5 mm (see OBSTACLE_CORE for the pads against obstacles).
CERTAIN_SELF_CONTACT = 0.0015
# m: PyBullet's box or cylinder obstacle is its core, the shape shrunk by OBSTACLE_CORE on every
# side, grown by OBSTACLE_CORE again (the margin inside it: edges rounded); a mesh link (margin
# 1 mm) touches it when their distance is at most 2 mm. Measured with GJK on the kernel's
# geometry against getClosestPoints at distance 0 (20,000 random placements each, a quarter
# overlapping, the others at exact gaps up to 6 mm, every moving link, openings 0 to 0.6): of the mesh links' pairs
# closer than CERTAIN_CONTACT to the core, 4,347 with boxes and 4,426 with cylinders, every one
# was a contact, and no pair without a contact was closer to the core than 2.0000 mm (boxes)
# or 1.9268 mm (cylinders): the 0.5 mm band is 7 times the worst departure. Not for the pads,
# boxes with their margin inside (PyBullet missed 19 of their 1,039 overlaps with boxes and
# cylinders), nor trapezoid prisms (the kernel has only their bounding box).
OBSTACLE_CORE = 0.001
CERTAIN_CONTACT = 0.0015
_KINDS = {"box": 0, "cylinder": 1, "trapezoid": 2}
LOOSENESS = 0.004  # m: a hull is split until its balls stick out this little ...
MOST_SPHERES = 4  # ... or it has this many (each costs in every check)
# The frames that carry collision geometry are kinematics.FRAMES, in the order of its chain.


@dataclass(frozen=True)
class LinkShape:
    """One link's collision geometry: vertices, the frame that carries them, and whether
    PyBullet collides it as a mesh (else as boxes)."""

    frame: str  # one of FRAMES
    pose: np.ndarray  # (4, 4) pose of the vertices' frame in the carrier frame
    vertices: np.ndarray  # (n, 3) collision vertices (PyBullet's convex hull points)
    mesh: bool  # PyBullet's geometry type, from Robot.collision_geometry

    def carried_vertices(self) -> np.ndarray:
        return self.vertices @ self.pose[:3, :3].T + self.pose[:3, 3]


@dataclass(frozen=True)
class Residual:
    """The tests of ``Robot.in_collision`` that the broad phase could not certify free.

    ``obstacle_pairs``: (link position in the collision model, obstacle index);
    ``self_pairs``: indices of self-collision pairs; ``ground``: indices into the ground links.
    """

    obstacle_pairs: tuple[tuple[int, int], ...]
    self_pairs: tuple[int, ...]
    ground: tuple[int, ...]


# --------------------------------------------------------------------------- spheres


def enclosing_spheres(vertices, looseness: float = LOOSENESS, most: int = MOST_SPHERES) -> tuple[np.ndarray, np.ndarray]:
    """Balls (centres (k, 3), radii (k,)) whose union contains the convex hull of ``vertices``.

    No margin is added. The hull is split into convex pieces: the piece whose ball sticks
    out farthest beyond it (along 64 directions) is cut in two across its longest principal
    axis, until no ball sticks out more than ``looseness`` or there are ``most`` pieces. A
    piece is kept as a point set whose hull it is: the points of its parent on its side of
    the cut, and the corners of the cut (the points where segments between the parent's
    points cross the plane, reduced to their 2-D convex hull); a ball containing those
    points contains the piece.
    """
    return _enclosing_spheres(np.ascontiguousarray(vertices, dtype=float).tobytes(), float(looseness), int(most))


@functools.lru_cache(maxsize=256)  # a pure function of its arguments: a per-process memo
def _enclosing_spheres(vertex_bytes: bytes, looseness: float, most: int) -> tuple[np.ndarray, np.ndarray]:
    v = np.unique(np.frombuffer(vertex_bytes).reshape(-1, 3), axis=0)

    def piece(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        c, r = _ball(points)
        out = float((c @ _DIRECTIONS.T + r - (points @ _DIRECTIONS.T).max(axis=0)).max())
        return points, c, r, out

    pieces = [piece(v)]
    while len(pieces) < most:
        j = max(range(len(pieces)), key=lambda i: pieces[i][3])
        if pieces[j][3] <= looseness:
            break
        halves = _split(pieces[j][0])
        if halves is None:
            break
        pieces[j : j + 1] = [piece(h) for h in halves]
    out = np.array([c for _, c, _, _ in pieces]), np.array([r for _, _, r, _ in pieces])
    for a in out:
        a.setflags(write=False)
    return out


def _split(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The point sets of conv(points) on either side of the plane through its centre
    across its longest principal axis (the cut's corners on both sides)."""
    mean = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - mean, full_matrices=False)
    axis = vt[0]
    t = (points - mean) @ axis
    cut = 0.5 * (t.min() + t.max())
    below, above = t < cut, t > cut
    if not below.any() or not above.any():
        return None
    # Segments between points on either side cross the plane; the cut polygon (the hull
    # cut by the plane) is the convex hull of these crossings (and of points on the plane).
    vb, va, tb, ta = points[below], points[above], t[below], t[above]
    lam = (cut - tb)[:, None] / (ta[None, :] - tb[:, None])
    cross = (vb[:, None, :] + lam[..., None] * (va[None, :, :] - vb[:, None, :])).reshape(-1, 3)
    cross = np.concatenate([cross, points[t == cut]])
    u, w = vt[1], vt[2]  # the plane's axes
    corners = cross[_hull2d(np.c_[cross @ u, cross @ w])]
    return np.concatenate([points[~above], corners]), np.concatenate([points[~below], corners])


def _hull2d(P: np.ndarray) -> np.ndarray:
    """Indices of the convex hull's vertices of 2-D points P (n, 2), counter-clockwise
    (quickhull: points on an edge may be left out, or kept, up to rounding)."""
    a, b = int(P[:, 0].argmin()), int(P[:, 0].argmax())  # on the hull (vertices or on an edge)
    if np.array_equal(P[a], P[b]):
        return np.array([a])
    idx = np.arange(len(P))
    side = _cross(P[a], P[b], P)
    lower = _quickhull(P, idx[side < 0], b, a)  # from b to a
    upper = _quickhull(P, idx[side > 0], a, b)  # from a to b
    return np.array([a, *lower[::-1], b, *upper[::-1]])


def _cross(a: np.ndarray, b: np.ndarray, P: np.ndarray) -> np.ndarray:
    """z of (b - a) x (P - a): positive for the points left of a -> b."""
    return (b[0] - a[0]) * (P[..., 1] - a[1]) - (b[1] - a[1]) * (P[..., 0] - a[0])


def _quickhull(P: np.ndarray, idx: np.ndarray, a: int, b: int) -> list[int]:
    """The hull's vertices strictly left of a -> b among P[idx], from a to b."""
    if not len(idx):
        return []
    far = int(idx[np.argmax(_cross(P[a], P[b], P[idx]))])
    left_a = idx[_cross(P[a], P[far], P[idx]) > 0]
    left_b = idx[_cross(P[far], P[b], P[idx]) > 0]
    return _quickhull(P, left_a, a, far) + [far] + _quickhull(P, left_b, far, b)


def _directions(n: int = 64) -> np.ndarray:
    """n roughly uniform unit vectors (a Fibonacci sphere)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


_DIRECTIONS = _directions()
SEPARATING_FACES = 48  # a link's largest hull faces whose normals are tried as separating axes


@functools.lru_cache(maxsize=256)  # a pure function of a link's vertices: a per-process memo
def _hull_data(vertex_bytes: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray]:
    """What the compiled certificates need of one link's hull: its faces, its points, the
    directions tried as separating axes (the first ones face normals, how many) and the
    hull's support along each."""
    vertices = np.frombuffer(vertex_bytes).reshape(-1, 3)
    points = _points_on_hull(vertices)
    dirs, n_faces = _separating_directions(points)
    out = _facets(vertices), points, dirs, n_faces, (points @ dirs.T).max(axis=0)
    for a in (out[0], out[1], out[2], out[4]):
        a.setflags(write=False)
    return out


FACE_POINTS = 64  # centres of a link's largest hull faces, tested for lying inside an obstacle


def _hull_largest_first(vertices: np.ndarray):
    """(hull, its triangles, their indices by decreasing area): the order the three users below
    take the hull's faces in."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(vertices)
    tri = vertices[hull.simplices]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return hull, tri, np.argsort(-area, kind="stable")


def _facets(vertices: np.ndarray) -> np.ndarray:
    """The hull's faces as rows (n, d): unit outward normal n, offset d (inside: n.x + d <= 0),
    largest first (a point outside usually fails one of them early)."""
    hull, _, order = _hull_largest_first(vertices)
    return np.ascontiguousarray(hull.equations[order])


def _points_on_hull(vertices: np.ndarray) -> np.ndarray:
    """The hull's vertices, then the centres of its largest faces (points of the hull too:
    one inside an obstacle shows a contact that no vertex shows, a box edge across a face)."""
    _, tri, order = _hull_largest_first(vertices)
    centres = tri.mean(axis=1)[order[:FACE_POINTS]]
    return np.concatenate([vertices, centres])


def _separating_directions(vertices: np.ndarray) -> tuple[np.ndarray, int]:
    """Unit directions to try as separating axes, and how many of them come first as face
    normals: the normals of the hull's largest faces (distinct ones, largest first), then
    64 roughly uniform directions. The support along each is exact, so every direction
    gives a valid certificate; these are the ones likely to separate."""
    hull, _, order = _hull_largest_first(vertices)
    faces: list[np.ndarray] = []
    for i in order:
        n = hull.equations[i, :3]
        if all(float(n @ f) < 0.999 for f in faces):  # not within 2.6 degrees of one taken
            faces.append(n)
            if len(faces) == SEPARATING_FACES:
                break
    out = np.concatenate([np.array(faces).reshape(-1, 3), _DIRECTIONS])
    return out / np.linalg.norm(out, axis=1, keepdims=True), len(faces)


def _ball(points: np.ndarray, iterations: int = 64, sample: int = 4096) -> tuple[np.ndarray, float]:
    """A small ball containing ``points``: its centre from Badoiu-Clarkson iterations on the
    points (of a subsample) extreme in a few directions, its radius the farthest point's."""
    some = points[:: max(1, len(points) // sample)]
    core = some[np.unique(np.argmax(_DIRECTIONS @ some.T, axis=1))]
    c = 0.5 * (core.min(axis=0) + core.max(axis=0))
    for i in range(iterations):
        far = core[np.argmax(((core - c) ** 2).sum(axis=1))]
        c = c + (far - c) / (i + 2)
    return c, float(np.sqrt(((points - c) ** 2).sum(axis=1).max()))


# --------------------------------------------------------------------------- obstacles


def _obstacle_rows(obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray]:
    """The obstacles' bounding boxes (a cylinder's and a trapezoid prism's contain them):
    rows (3 n, 4) [R^T | -R^T p] mapping homogeneous world points to each box's frame, and
    the half extents (3 n, 1).

    In Python floats, one obstacle at a time: an episode sets a scene's obstacles every
    iteration and the transport's every frame, mostly one to a few, where numpy's per-call
    overhead was most of the cost. The arithmetic is numpy's of before, term for term and in
    its order (tests/test_broad_phase.py holds the two equal to the bit)."""
    for o in obstacles:
        if o.shape not in ("box", "cylinder", "trapezoid"):
            raise ValueError(f"unknown obstacle shape {o.shape!r}")
    n = len(obstacles)
    if not n:
        return np.zeros((0, 4)), np.zeros((0, 1))
    rows, half = [], []
    for o in obstacles:
        x, y, z, w = o.orientation
        norm = math.sqrt(x * x + y * y + z * z + w * w)
        x, y, z, w = x / norm, y / norm, z / norm, w / norm  # as geometry.quat_to_matrix
        px, py, pz = o.position
        # R^T's rows are R's columns.
        a, b, c = 1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)
        rows.append((a, b, c, -(a * px + b * py + c * pz)))
        a, b, c = 2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w)
        rows.append((a, b, c, -(a * px + b * py + c * pz)))
        a, b, c = 2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)
        rows.append((a, b, c, -(a * px + b * py + c * pz)))
        sx, sy, sz = o.size
        half += ((sx / 2,), (sy / 2,), (sz / 2,))
    return np.array(rows, dtype=float), np.array(half, dtype=float)


# --------------------------------------------------------------------------- tables


def _support_table(u: np.ndarray, w: np.ndarray, m: int) -> list[float]:
    """:func:`_table`, memoised per process (every planning scene builds the same tables)."""
    return _memo_table(np.ascontiguousarray(u, dtype=float).tobytes(), np.ascontiguousarray(w, dtype=float).tobytes(), int(m))


@functools.lru_cache(maxsize=64)  # a pure function of its arguments
def _memo_table(u_bytes: bytes, w_bytes: bytes, m: int) -> list[float]:
    return _table(np.frombuffer(u_bytes), np.frombuffer(w_bytes), m)


def _table(u: np.ndarray, w: np.ndarray, m: int) -> list[float]:
    """Upper bounds on h(a) = max over points of (u sin a + w cos a), per cell of a.

    The points (u, w) in a plane turn with a; h is the support function of their hull in
    direction (sin a, cos a). Entry k bounds h on [a_k, a_k+1], a_k = -pi + 2 pi k / m, and on
    the neighbouring cells (so that rounding of the cell index is harmless): a direction
    between d1 and d2 (at angle D) is x d1 + y d2 with x, y >= 0 and 1 <= x + y <= 1 / cos(D / 2),
    so h there is at most H / cos(D / 2) for H = max(h(d1), h(d2)) >= 0, and at most H if H < 0.
    """
    a = -math.pi + 2 * math.pi * np.arange(m) / m
    h = (u[:, None] * np.sin(a) + w[:, None] * np.cos(a)).max(axis=0)
    H = np.maximum(np.roll(h, 1), np.roll(h, -2))  # at a_k-1 and a_k+2
    return np.where(H >= 0.0, H / math.cos(3 * math.pi / m), H).tolist()


_TABLE_SIZE = 4096


def _cell(angle: float) -> int:
    """The cell of a support table holding ``angle``."""
    return math.floor((angle + math.pi) * (_TABLE_SIZE / (2 * math.pi))) % _TABLE_SIZE


# --------------------------------------------------------------------------- broad phase


def _index(idx: np.ndarray) -> slice | np.ndarray:
    """A slice for a contiguous ascending index array (views instead of copies)."""
    if len(idx) and (np.diff(idx) == 1).all():
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


_DEEP = 100.0  # m: half extent of the box under z = 0 that stands for the ground
_TABLE_FRAMES = tuple(FRAMES.index(n) for n in ("upper_arm_link", "forearm_link", "wrist_1_link"))  # turned by Ry(a2..a4) in S
_TABLE_ROWS = [3 * f + 2 for f in _TABLE_FRAMES]  # their z rows in the frame stack
_FOREARM = FRAMES.index("forearm_link")
_WRIST_FRAMES = tuple(FRAMES.index(n) for n in ("wrist_2_link", "wrist_3_link", "tool0"))  # and the gripper on tool0
assert (_TABLE_FRAMES, _FOREARM, _WRIST_FRAMES) == ((2, 3, 4), 3, (5, 6, 7))  # the kernels' layout


class BroadPhase:
    """Spheres, planes and vertices of one robot's links, the scene's obstacles, the tests.

    ``shapes``: per link of the robot's collision model (in its ``link_list`` order) the
    link's geometry; ``self_a``/``self_b``: positions of the self-collision pairs;
    ``obstacle_links``/``ground_links``: the positions tested against obstacles and the
    ground (the same links). :meth:`classify` is the compiled kernel's verdict (FREE,
    COLLIDING, UNDECIDED); :meth:`residual`, :meth:`within_residual` (the planning scene's
    check) and :meth:`run_residual` (its edges) also give, for an undecided configuration,
    the tests left to PyBullet.
    """

    def __init__(
        self,
        shapes: Sequence[LinkShape],
        self_a,
        self_b,
        obstacle_links,
        ground_links,
        margin: float = MARGIN,
        looseness: float = LOOSENESS,
        most: int = MOST_SPHERES,
    ) -> None:
        self.margin = float(margin)
        self.shapes = tuple(shapes)
        frame_index = {name: i for i, name in enumerate(FRAMES)}
        self.link_frame = np.array([frame_index[s.frame] for s in shapes])
        self.self_a = np.asarray(self_a, dtype=int)
        self.self_b = np.asarray(self_b, dtype=int)
        self.obstacle_links = np.asarray(obstacle_links, dtype=int)
        self.ground_links = np.asarray(ground_links, dtype=int)
        if sorted(self.ground_links.tolist()) != sorted(self.obstacle_links.tolist()):
            raise ValueError("the broad phase tests the same links against the obstacles and the ground")
        hulls = self._spheres(looseness, most)
        self._planes(hulls)
        self._sphere_pairs()
        self._k_robot = self._packed()
        self._record_maps()
        self.set_obstacles(())

    # ------------------------------------------------------------------ the robot's tests, built once

    def _spheres(self, looseness: float, most: int) -> dict[int, np.ndarray]:
        """The links' spheres, grouped by link in link order, and those tested against the
        obstacles and the ground; returns each carrier frame's vertices (its links' hulls)."""
        shapes = self.shapes
        centres, radii, link = [], [], []
        for k, shape in enumerate(shapes):
            c, r = enclosing_spheres(shape.vertices, looseness, most)
            centres.append(c @ shape.pose[:3, :3].T + shape.pose[:3, 3])
            radii.append(r + self.margin)
            link += [k] * len(r)
        self.link = np.array(link)  # (S,) link position of each sphere
        self.frame = self.link_frame[self.link]  # (S,) carrier frame of each sphere
        self.centre = np.concatenate(centres)  # (S, 3) in the carrier frame
        self.radius = np.concatenate(radii)  # (S,) margin included
        hulls = {
            f: np.concatenate([shapes[k].carried_vertices() for k in np.flatnonzero(self.link_frame == f)])
            for f in sorted(set(self.link_frame.tolist()))
        }

        # Obstacle and ground spheres.
        self._obs = _index(np.concatenate([np.flatnonzero(self.link == k) for k in self.obstacle_links]))
        self._obs_r2 = self.radius[self._obs] ** 2
        self._obs_link = self.link[self._obs]
        return hulls

    def _planes(self, hulls: dict[int, np.ndarray]) -> None:
        """The support tables (see the module docstring) and the self pairs their planes separate."""
        # Ground. The table frames (carrying one ground link each) are bounded by their table;
        # for the others, spheres, then the vertices of the frames whose spheres are near.
        self._tables: dict[int, list] = {}
        for f in _TABLE_FRAMES:
            if (self.link_frame[self.ground_links] == f).sum() == 1 and (self.link_frame == f).sum() == 1:
                self._tables[f] = _support_table(hulls[f][:, 0], -hulls[f][:, 2], _TABLE_SIZE)
        self._ground_mask = ~np.isin(self.frame[self._obs], list(self._tables))  # (So,)

        # Self pairs with a plane (see the module docstring): the base and a table frame
        # (no spheres: they never clear the upper arm), the forearm and a wrist frame.
        self._above_base = (float(hulls[0][:, 2].max()) if 0 in hulls else math.inf) + 2 * self.margin
        self._self_frames = [(int(self.link_frame[a]), int(self.link_frame[b])) for a, b in zip(self.self_a, self.self_b)]
        self._forearm_top = None  # bound on the forearm's z in wrist_1, a table of pi/2 + q4
        if _FOREARM in hulls:
            V = hulls[_FOREARM]  # wrist_1 = forearm * Trans(0, 0, A3) * Ry(pi/2 + q4)
            self._forearm_top = _support_table(V[:, 0], V[:, 2] - A3, _TABLE_SIZE)
        self._wrist_bottoms: dict[int, tuple[float, list | None]] = {}  # frame -> (z, table of q6 to subtract)
        if self._forearm_top is not None:
            to_wrist_3 = _rpy_matrix(*TOOL0_ORIGIN)
            for f in _WRIST_FRAMES:
                if f not in hulls:
                    continue
                if f == 5:  # wrist_2 = wrist_1 * Trans(0, W1, 0) * Rz(q5): its z is fixed
                    self._wrist_bottoms[f] = (float(hulls[f][:, 2].min()), None)
                    continue
                # wrist_3 = wrist_2 * Trans(0, 0, D5) * Ry(q6), tool0 fixed on wrist_3
                V = hulls[f] if f == 6 else hulls[f] @ to_wrist_3[:3, :3].T + to_wrist_3[:3, 3]
                self._wrist_bottoms[f] = (D5, _support_table(V[:, 0], -V[:, 2], _TABLE_SIZE))
        self._plane_pairs: dict[tuple[int, int], list[int]] = {}
        for i, (fa, fb) in enumerate(self._self_frames):
            if (fa == 0 and fb in self._tables) or (fa == _FOREARM and fb in self._wrist_bottoms):
                self._plane_pairs.setdefault((fa, fb), []).append(i)
        self._wrist_bottoms = {f: v for f, v in self._wrist_bottoms.items() if (_FOREARM, f) in self._plane_pairs}

    def _sphere_pairs(self) -> None:
        """The pairs of spheres of each self pair of links, but the base's with a table frame
        (their plane alone tests them: the spheres never clear the upper arm)."""
        ia, ib, starts, ids = [], [], [], []
        for i, (a, b) in enumerate(zip(self.self_a, self.self_b)):
            if self._self_frames[i][0] == 0 and self._self_frames[i] in self._plane_pairs:
                continue
            sa, sb = np.flatnonzero(self.link == a), np.flatnonzero(self.link == b)
            starts.append(len(ia))
            ids.append(i)
            ia += np.repeat(sa, len(sb)).tolist()
            ib += np.tile(sb, len(sa)).tolist()
        self._self_a, self._self_b = np.array(ia, dtype=int), np.array(ib, dtype=int)
        self._self_starts = np.array(starts, dtype=int)
        self._self_ids = np.array(ids, dtype=int)  # the self pair of each group of sphere pairs
        self._self_r2 = (self.radius[self._self_a] + self.radius[self._self_b]) ** 2

    def _packed(self) -> tuple[np.ndarray, np.ndarray]:
        """The robot's arrays as the compiled kernel (:mod:`.sphere_kernel`) reads them, packed."""
        shapes = self.shapes
        self._k_centre = np.ascontiguousarray(self.centre)
        self._k_frame = self.frame.astype(np.int64)
        self._k_obs = np.arange(len(self.radius))[self._obs].astype(np.int64)
        self._k_obs_link = self._obs_link.astype(np.int64)
        self._k_obs_ground = self._ground_mask.copy()
        self._k_link_frame = self.link_frame.astype(np.int64)
        hulls = [_hull_data(np.ascontiguousarray(s.carried_vertices(), dtype=float).tobytes()) for s in shapes]
        facets, points, dirs, _, support = zip(*hulls)  # the face count is not read
        self._k_fstart = np.cumsum([0] + [len(f) for f in facets]).astype(np.int64)
        self._k_facets = np.ascontiguousarray(np.concatenate(facets))
        self._k_vstart = np.cumsum([0] + [len(v) for v in points]).astype(np.int64)
        self._k_verts = np.ascontiguousarray(np.concatenate(points))
        self._k_dstart = np.cumsum([0] + [len(d) for d in dirs]).astype(np.int64)
        self._k_dirs = np.ascontiguousarray(np.concatenate(dirs))
        self._k_support = np.concatenate(support)
        self._k_sphere_link = self.link.astype(np.int64)
        self._k_table_frames = np.array(sorted(self._tables), dtype=np.int64)
        self._k_tables = np.array([self._tables[f] for f in sorted(self._tables)], dtype=float).reshape(-1, _TABLE_SIZE)
        self._k_pair_plane = np.full(len(self._self_a), -1, dtype=np.int64)  # the wrist frame of a (forearm, wrist) plane
        ends = [*self._self_starts[1:].tolist(), len(self._self_a)]
        for start, end, i in zip(self._self_starts.tolist(), ends, self._self_ids.tolist()):
            fa, fb = self._self_frames[i]
            if fa == _FOREARM and (fa, fb) in self._plane_pairs and fb in self._wrist_bottoms:
                self._k_pair_plane[start:end] = fb
        self._k_forearm_top = np.array(self._forearm_top if self._forearm_top is not None else [], dtype=float)
        self._k_wrist_z = np.zeros(len(FRAMES))
        self._k_wrist_table = np.full(len(FRAMES), -1, dtype=np.int64)
        wrist_tables = []
        for f, (z, table) in self._wrist_bottoms.items():
            self._k_wrist_z[f] = z
            if table is not None:
                self._k_wrist_table[f] = len(wrist_tables)
                wrist_tables.append(table)
        self._k_wrist_tables = np.array(wrist_tables, dtype=float).reshape(-1, _TABLE_SIZE)
        return sphere_kernel.pack(
            centre=self._k_centre, frame=self._k_frame, obs=self._k_obs,
            obs_link=self._k_obs_link, obs_ground=self._k_obs_ground, obs_r2=self._obs_r2, link_frame=self._k_link_frame,
            vstart=self._k_vstart, verts=self._k_verts, dstart=self._k_dstart, dirs=self._k_dirs,
            support=self._k_support, sphere_link=self._k_sphere_link, fstart=self._k_fstart,
            facets=self._k_facets, self_a=self._self_a, self_b=self._self_b, self_r2=self._self_r2,
            pair_plane=self._k_pair_plane, table_frames=self._k_table_frames, tables=self._k_tables,
            above_base=self._above_base, forearm_top=self._k_forearm_top, wrist_z=self._k_wrist_z,
            wrist_table=self._k_wrist_table, wrist_tables=self._k_wrist_tables, top_margin=CERTAIN_SELF_GAP,
            gap=CERTAIN_GAP, depth=CERTAIN_DEPTH, ground_tolerance=GROUND_TOLERANCE,
            self_contact_gap=CERTAIN_SELF_CONTACT, contact_frames=FRAMES.index("tool0"),
            mesh_link=[s.mesh for s in shapes], contact_gap=CERTAIN_CONTACT,
            core=OBSTACLE_CORE, hull_gap=HULL_GAP, hull_self_gap=HULL_SELF_GAP,
        )

    # ------------------------------------------------------------------ obstacles

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        """The obstacles, in the order of the scene's bodies."""
        rows, half = _obstacle_rows(obstacles)
        self._n_obstacles = len(obstacles)
        # The ground is one more box, of half extent _DEEP under z = 0, last.
        ground = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, _DEEP]])
        self._obs_h = np.concatenate([rows, ground])
        self._obs_half = np.concatenate([half, np.full((3, 1), _DEEP)])
        self._k_obs_half = np.ascontiguousarray(self._obs_half[:, 0])
        self._k_kinds = np.array([_KINDS[o.shape] for o in obstacles], dtype=np.int64)
        self._args = self._kernel_args()
        # The record the recording calls fill; zero between calls (a FREE verdict writes nothing).
        self._rec = np.zeros(sphere_kernel.record_size(len(self.link_frame), self._n_obstacles), dtype=np.int64)

    # ------------------------------------------------------------------ what is left

    def _record_maps(self) -> None:
        """How the compiled record's entries name the robot's tests (:meth:`residual`)."""
        self._ground_of_link = {int(l): g for g, l in enumerate(self.ground_links.tolist())}
        pair_of_links: dict[tuple[int, int], int] = {}
        for i, (a, b) in enumerate(zip(self.self_a.tolist(), self.self_b.tolist())):
            if (a, b) in pair_of_links:
                raise ValueError(f"self pair of links {(a, b)} listed twice")
            pair_of_links[(a, b)] = i
        self._pair_of_links = pair_of_links
        self._base_plane_pairs = {fb: pairs for (fa, fb), pairs in self._plane_pairs.items() if fa == 0}

    def residual(self, q: np.ndarray) -> bool | Residual:
        """One configuration (6,): True (certainly free), False (certainly colliding), or the
        tests of ``Robot.in_collision`` that the compiled certificates left (for PyBullet):
        :meth:`classify`'s verdict, with what an UNDECIDED one left recorded."""
        return self._verdict(sphere_kernel.classify_recorded(np.asarray(q, dtype=np.float64), *self._args, self._rec))

    def within_residual(self, q: np.ndarray, limits: np.ndarray) -> bool | Residual:
        """:meth:`residual` for q (6,) inside the joint limits [-limits, limits], else False;
        one compiled call (the planning scene's check)."""
        return self._verdict(sphere_kernel.classify_within_recorded(q, limits, *self._args, self._rec))

    def run_residual(self, qs: np.ndarray, start: int, stop: int, limits: np.ndarray) -> tuple[int, bool | Residual]:
        """The first of the rows qs[start:stop] that is not certified free (outside the joint
        limits counts as colliding), answered as :meth:`within_residual` answers it, or
        (stop, True) when all rows are certified free; one compiled call."""
        j, verdict = sphere_kernel.classify_run_recorded(qs, start, stop, limits, *self._args, self._rec)
        return j, self._verdict(verdict)

    def _verdict(self, verdict: int) -> bool | Residual:
        """The kernel's verdict, an UNDECIDED one as the tests its record left; the record zeroed."""
        if verdict == sphere_kernel.FREE:
            return True
        rec = self._rec
        try:  # the record is zeroed whatever happens, so that no later verdict reads this one's
            return False if verdict == sphere_kernel.COLLIDING else self._decode(rec)
        finally:
            rec[:] = 0  # (a COLLIDING verdict leaves the pairs recorded before it was certified)

    def _decode(self, rec: np.ndarray) -> Residual:
        """The tests an UNDECIDED verdict's record left."""
        # A handful of entries are set: walk them in order (the layout of record_size), so
        # the pairs come sorted by link, then obstacle.
        n_links, nb = len(self.link_frame), self._n_obstacles + 1
        boxes_end = n_links * nb
        self_end = boxes_end + n_links * n_links
        pairs, ground, left = [], [], set()
        for i in np.flatnonzero(rec).tolist():
            if i < boxes_end:
                link, box = divmod(i, nb)
                if box < nb - 1:
                    pairs.append((link, box))
                else:  # the ground, the last box
                    ground.append(self._ground_of_link[link])
            elif i < self_end:
                left.add(self._pair_of_links[divmod(i - boxes_end, n_links)])
            else:  # carrier frame f's plane over the base did not separate it
                left.update(self._base_plane_pairs.get(i - self_end, ()))
        return Residual(tuple(pairs), tuple(sorted(left)), tuple(sorted(ground)))

    def _kernel_args(self) -> tuple:
        """What :func:`.sphere_kernel.classify` reads after q: the robot's packed arrays, the obstacles."""
        return (*self._k_robot, self._obs_h, self._k_obs_half, self._k_kinds)

    def classify(self, q: np.ndarray) -> int:
        """:data:`~.sphere_kernel.FREE`, ``COLLIDING`` or ``UNDECIDED`` (ask :meth:`check`
        and PyBullet), compiled: certificates that agree with PyBullet's answer."""
        return sphere_kernel.classify(q, *self._args)


__all__ = [
    "FRAMES",
    "GROUND_TOLERANCE",
    "LOOSENESS",
    "MARGIN",
    "MOST_SPHERES",
    "BroadPhase",
    "LinkShape",
    "Residual",
    "enclosing_spheres",
]
