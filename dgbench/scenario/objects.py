"""The seven graspable YCB objects, as compounds of convex parts (numpy only).

Dimensions and masses are the published ones of the YCB object set (Calli et al., "The YCB
object and model set: towards common benchmarks for manipulation research", ICAR 2015 /
"Benchmarking in manipulation research", IEEE RAM 2015, Table 1: object, dimensions in mm,
mass in g). The table gives overall sizes only; the split of each object into parts
(shoulder heights, cap sizes, wall thickness, handle) is ours, chosen to look like the
object while keeping the published bounding box exactly.

Frame of every object: origin at the centre of the bottom face, z up; x is the object's
thinnest horizontal side (the one a 2F-85 closes across). The mug's handle points to +x.
PyBullet needs convex pieces, hence the parts; the mug is hollow (bottom + wall ring), so its
compound is concave, as are the bottles (body + shoulder + cap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..geometry import quat_to_matrix

SHAPES = ("box", "cylinder", "mesh")
IDENTITY = (0.0, 0.0, 0.0, 1.0)


# --------------------------------------------------------------------------- convex hulls


def convex_hull(vertices: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Facet planes and a triangulation of the convex hull of a small point set.

    Returns (normals (F, 3), offsets (F,), triangles (T, 3) of vertex indices, outward).
    Brute force over vertex triples, which is exact and fast for the few dozen vertices of
    our parts, and keeps this module free of scipy.
    """
    v = np.asarray(vertices, dtype=float)
    i, j, k = np.meshgrid(*[np.arange(len(v))] * 3, indexing="ij")
    ordered = (i < j) & (j < k)
    triples = np.c_[i[ordered], j[ordered], k[ordered]]
    n = np.cross(v[triples[:, 1]] - v[triples[:, 0]], v[triples[:, 2]] - v[triples[:, 0]])
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 1e-12
    n = n[keep] / norm[keep, None]
    d = np.einsum("ij,ij->i", n, v[triples[keep, 0]])
    s = v @ n.T - d  # (V, candidate planes)
    out = np.all(s <= tol, axis=0)
    inn = np.all(s >= -tol, axis=0)
    normals = np.concatenate([n[out], -n[inn]])
    offsets = np.concatenate([d[out], -d[inn]])
    _, first = np.unique(np.round(np.c_[normals, offsets], 7), axis=0, return_index=True)
    first = np.sort(first)
    normals, offsets = normals[first], offsets[first]
    triangles = []
    for nrm, off in zip(normals, offsets):
        ids = np.flatnonzero(np.abs(v @ nrm - off) <= 1e-7)
        centre = v[ids].mean(axis=0)
        u = v[ids[0]] - centre
        u /= np.linalg.norm(u)
        w = np.cross(nrm, u)
        rel = v[ids] - centre
        ids = ids[np.argsort(np.arctan2(rel @ w, rel @ u))]  # counter-clockwise about nrm
        triangles += [(ids[0], ids[k], ids[k + 1]) for k in range(1, len(ids) - 1)]
    return normals, offsets, np.array(triangles, dtype=int)


# --------------------------------------------------------------------------- parts


@dataclass(frozen=True)
class Part:
    """One convex piece of an object, posed in the object frame.

    box: `size` = side lengths. cylinder: `size` = (2r, 2r, height), axis along local z.
    mesh: the convex hull of `vertices` (given in the part frame); `size` is their extent.
    """

    shape: str
    size: tuple[float, float, float]
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = IDENTITY
    vertices: tuple[tuple[float, float, float], ...] = ()
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)
    # Hull of a mesh part, computed once at construction (a pure function of `vertices`).
    _hull: tuple = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValueError(f"unknown part shape {self.shape!r}; expected one of {SHAPES}")
        if self.shape == "cylinder" and not math.isclose(self.size[0], self.size[1]):
            raise ValueError(f"cylinder size must be (2r, 2r, h), got {self.size}")
        if self.shape == "mesh":
            if len(self.vertices) < 4:
                raise ValueError("a mesh part needs at least 4 vertices")
            hull = convex_hull(np.asarray(self.vertices, dtype=float))
            for a in hull:
                a.flags.writeable = False
            object.__setattr__(self, "_hull", hull)

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_matrix(self.orientation)

    def to_part(self, points: np.ndarray) -> np.ndarray:
        """Object-frame points (N, 3) in the part frame."""
        return (np.asarray(points, dtype=float) - self.position) @ self.rotation

    def half_spaces(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) with the part = {x in part frame : A x <= b}; boxes and meshes only."""
        if self.shape == "box":
            h = np.asarray(self.size) / 2
            a = np.vstack([np.eye(3), -np.eye(3)])
            return a, np.concatenate([h, h])
        if self.shape == "mesh":
            return self._hull[0], self._hull[1]
        raise ValueError("a cylinder has no half-space form")

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Which object-frame points lie inside the part grown by `margin`."""
        q = self.to_part(points)
        if self.shape == "cylinder":
            r, h = self.size[0] / 2, self.size[2] / 2
            return (np.hypot(q[:, 0], q[:, 1]) <= r + margin) & (np.abs(q[:, 2]) <= h + margin)
        a, b = self.half_spaces()
        return np.all(q @ a.T <= b + margin, axis=1)

    def corner_points(self) -> np.ndarray:
        """Points (part frame) whose hull bounds the part: box corners, mesh vertices, and
        for a cylinder its two end circles sampled every 5 degrees."""
        if self.shape == "box":
            s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
            return s * np.asarray(self.size) / 2
        if self.shape == "mesh":
            return np.asarray(self.vertices, dtype=float)
        t = np.radians(np.arange(0, 360, 5))
        r, h = self.size[0] / 2, self.size[2] / 2
        ring = np.c_[r * np.cos(t), r * np.sin(t)]
        return np.vstack([np.c_[ring, np.full(len(t), -h)], np.c_[ring, np.full(len(t), h)]])

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds in the object frame (exact for boxes and meshes)."""
        rot = self.rotation
        if self.shape == "cylinder":
            r, h = self.size[0] / 2, self.size[2] / 2
            axis = rot[:, 2]
            half = h * np.abs(axis) + r * np.sqrt(np.clip(1 - axis**2, 0, 1))
            return np.asarray(self.position) - half, np.asarray(self.position) + half
        pts = self.corner_points() @ rot.T + self.position
        return pts.min(axis=0), pts.max(axis=0)

    def mass_properties(self) -> tuple[float, np.ndarray, np.ndarray]:
        """(volume, centroid in the object frame, inertia tensor per unit density about the
        centroid in object axes), uniform density."""
        rot = self.rotation
        if self.shape == "box":
            x, y, z = self.size
            vol = x * y * z
            local = vol / 12 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])
            centre = np.zeros(3)
        elif self.shape == "cylinder":
            r, h = self.size[0] / 2, self.size[2]
            vol = math.pi * r * r * h
            side = vol * (3 * r * r + h * h) / 12
            local = np.diag([side, side, vol * r * r / 2])
            centre = np.zeros(3)
        else:
            vol, centre, local = _mesh_mass_properties(np.asarray(self.vertices, dtype=float), self._hull[2])
        return vol, rot @ centre + self.position, rot @ local @ rot.T

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices, outward triangles) of a mesh part, in the part frame."""
        if self.shape != "mesh":
            raise ValueError("only mesh parts have a triangle mesh")
        return np.asarray(self.vertices, dtype=float), self._hull[2]


def _mesh_mass_properties(v: np.ndarray, tris: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Volume, centroid and unit-density inertia (about the centroid) of a convex hull,
    by summing the tetrahedra that join an interior point to each hull triangle."""
    o = v.mean(axis=0)
    a, b, c = v[tris[:, 0]] - o, v[tris[:, 1]] - o, v[tris[:, 2]] - o
    vols = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6
    vol = vols.sum()
    cent = (vols[:, None] * (a + b + c) / 4).sum(axis=0) / vol
    # Second moments of each tetrahedron (with a vertex at o): C = V/20 (sum pp^T + s s^T).
    s = a + b + c
    cov = (
        np.einsum("i,ij,ik->jk", vols, a, a)
        + np.einsum("i,ij,ik->jk", vols, b, b)
        + np.einsum("i,ij,ik->jk", vols, c, c)
        + np.einsum("i,ij,ik->jk", vols, s, s)
    ) / 20
    cov -= vol * np.outer(cent, cent)
    inertia = np.trace(cov) * np.eye(3) - cov
    return float(vol), cent + o, inertia


# --------------------------------------------------------------------------- objects


@dataclass(frozen=True)
class ObjectSpec:
    """A graspable object: published data plus its convex parts (uniform density).

    `dimensions` are the table's (x, y, z) extents in metres in our object frame; for the
    mug they are the body's (80 mm diameter, 82 mm height), the handle comes on top.
    """

    name: str
    ycb_id: str
    mass: float  # kg
    friction: float  # lateral friction coefficient given to PyBullet
    parts: tuple[Part, ...]
    dimensions: tuple[float, float, float]
    aabb_min: tuple[float, float, float] = field(init=False)
    aabb_max: tuple[float, float, float] = field(init=False)

    def __post_init__(self) -> None:
        lows, highs = zip(*(p.aabb() for p in self.parts))
        object.__setattr__(self, "aabb_min", tuple(float(x) for x in np.min(lows, axis=0)))
        object.__setattr__(self, "aabb_max", tuple(float(x) for x in np.max(highs, axis=0)))

    @property
    def extents(self) -> tuple[float, float, float]:
        """Full size of the bounding box (x, y, z)."""
        return tuple(float(h - l) for l, h in zip(self.aabb_min, self.aabb_max))

    @property
    def height(self) -> float:
        return self.aabb_max[2]

    def mass_properties(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre of mass, inertia tensor about it) in the object frame, for `mass`
        spread uniformly over the parts' volume (the parts do not overlap)."""
        props = [p.mass_properties() for p in self.parts]
        volume = sum(v for v, _, _ in props)
        com = sum(v * c for v, c, _ in props) / volume
        density = self.mass / volume
        inertia = np.zeros((3, 3))
        for v, c, j in props:
            d = c - com
            inertia += density * (j + v * (d @ d * np.eye(3) - np.outer(d, d)))
        return com, inertia

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Which object-frame points lie inside the object grown by `margin`."""
        pts = np.asarray(points, dtype=float)
        inside = np.zeros(len(pts), dtype=bool)
        for part in self.parts:
            inside |= part.contains(pts, margin)
        return inside


# --------------------------------------------------------------------------- shape helpers


def _rounded_rect(wx: float, wy: float, radius: float, per_corner: int = 5) -> np.ndarray:
    """Convex polygon (N, 2), counter-clockwise, of a wx x wy rectangle with round corners."""
    pts = []
    for k, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        cx, cy = sx * (wx / 2 - radius), sy * (wy / 2 - radius)
        for t in np.linspace(0, math.pi / 2, per_corner) + k * math.pi / 2:
            pts.append((cx + radius * math.cos(t), cy + radius * math.sin(t)))
    return np.array(pts)


def _circle(diameter: float, n: int = 24) -> np.ndarray:
    t = np.arange(n) * 2 * math.pi / n
    return np.c_[diameter / 2 * np.cos(t), diameter / 2 * np.sin(t)]


def _loft(bottom: np.ndarray, top: np.ndarray, height: float) -> tuple[tuple[float, float, float], ...]:
    """Vertices of the convex hull of two horizontal polygons, centred on z = 0."""
    h = height / 2
    pts = np.vstack([np.c_[bottom, np.full(len(bottom), -h)], np.c_[top, np.full(len(top), h)]])
    return tuple(tuple(round(float(x), 9) for x in p) for p in pts)


def _mesh(bottom: np.ndarray, top: np.ndarray, z0: float, z1: float, rgba) -> Part:
    verts = _loft(bottom, top, z1 - z0)
    extent = np.ptp(np.asarray(verts), axis=0)
    return Part("mesh", tuple(float(e) for e in extent), (0.0, 0.0, (z0 + z1) / 2), IDENTITY, verts, rgba)


def _box(size, z0: float, rgba, xy=(0.0, 0.0)) -> Part:
    return Part("box", tuple(size), (xy[0], xy[1], z0 + size[2] / 2), IDENTITY, (), rgba)


def _cylinder(diameter: float, z0: float, z1: float, rgba) -> Part:
    return Part("cylinder", (diameter, diameter, z1 - z0), (0.0, 0.0, (z0 + z1) / 2), IDENTITY, (), rgba)


def _mug_parts() -> tuple[Part, ...]:
    """Bottom disc, a wall ring of 24 convex sectors between two 24-gons (outer apothem 40
    mm, so the body is exactly 80 mm across its flats; 5 mm wall), and a three-bar handle
    on +x (15 mm thick, reaching x = 66 mm, opening 34 mm high)."""
    red, dark = (0.75, 0.12, 0.1, 1.0), (0.6, 0.08, 0.07, 1.0)
    apothem, wall, bottom, height, n = 0.040, 0.005, 0.006, 0.082, 24
    parts = [_cylinder(2 * apothem, 0.0, bottom, red)]
    half = math.pi / n
    for k in range(n):
        corners = []
        for a in (apothem, apothem - wall):
            r = a / math.cos(half)
            corners += [(r * math.cos(k * 2 * half + s), r * math.sin(k * 2 * half + s)) for s in (-half, half)]
        ring = np.array(corners)
        parts.append(_mesh(ring, ring, bottom, height, red))
    x0, x1, t, bar = apothem, 0.066, 0.015, 0.010
    parts.append(_box((x1 - x0, t, bar), 0.062, dark, ((x0 + x1) / 2, 0.0)))
    parts.append(_box((x1 - x0, t, bar), 0.018, dark, ((x0 + x1) / 2, 0.0)))
    parts.append(_box((bar, t, 0.062 - 0.028), 0.028, dark, (x1 - bar / 2, 0.0)))
    return tuple(parts)


def _bottle(depth, width, corner, body_top, neck_d, neck_z, cap_d, top, body_rgba, cap_rgba) -> tuple[Part, ...]:
    """Body (rounded-rectangle prism), shoulder (loft from the body section to the neck
    circle), cap (cylinder). The loft's circle has the same vertex count as the body."""
    section = _rounded_rect(depth, width, corner)
    neck = _circle(neck_d, len(section))
    return (
        _mesh(section, section, 0.0, body_top, body_rgba),
        _mesh(section, neck, body_top, neck_z, body_rgba),
        _cylinder(cap_d, neck_z, top, cap_rgba),
    )


def _mm(*values: float) -> tuple[float, ...]:
    return tuple(v / 1000 for v in values)


def _build() -> tuple[ObjectSpec, ...]:
    # Calli et al. 2015, Table 1 (mm, g): cracker box 60x158x210, 411; sugar box 38x89x175, 514;
    # tomato soup can 66x101, 349; potted meat can 50x97x82, 370; mustard bottle 50x85x175, 603;
    # bleach cleanser 250x98x65, 1131; mug 80x82, 118.
    cracker = _mm(60, 158, 210)
    sugar = _mm(38, 89, 175)
    soup = _mm(66, 66, 101)
    meat = _mm(50, 97, 82)
    mustard = _mm(50, 85, 175)
    bleach = _mm(65, 98, 250)  # the table lists height x width x depth
    mug = _mm(80, 80, 82)
    # Friction: cardboard, tin-plate and plastic against rubber pads are all well above 0.5;
    # these are plausible and keep the product with PyBullet's default link friction (0.5)
    # or a rubber pad's (1.0) in a realistic range.
    return (
        ObjectSpec(
            "cracker_box", "003_cracker_box", 0.411, 0.7,
            (_box(cracker, 0.0, (0.8, 0.15, 0.1, 1.0)),), cracker,
        ),
        ObjectSpec(
            "sugar_box", "004_sugar_box", 0.514, 0.7,
            (_box(sugar, 0.0, (0.95, 0.9, 0.55, 1.0)),), sugar,
        ),
        ObjectSpec(
            "tomato_soup_can", "005_tomato_soup_can", 0.349, 0.6,
            (_cylinder(soup[0], 0.0, soup[2], (0.8, 0.1, 0.1, 1.0)),), soup,
        ),
        ObjectSpec(
            "potted_meat_can", "010_potted_meat_can", 0.370, 0.6,
            (_mesh(_rounded_rect(*meat[:2], 0.010), _rounded_rect(*meat[:2], 0.010),
                   0.0, meat[2], (0.2, 0.3, 0.7, 1.0)),),
            meat,
        ),
        ObjectSpec(
            "mustard_bottle", "006_mustard_bottle", 0.603, 0.6,
            _bottle(*mustard[:2], 0.020, 0.120, 0.028, 0.145, 0.028, mustard[2],
                    (0.95, 0.8, 0.05, 1.0), (0.9, 0.9, 0.1, 1.0)),
            mustard,
        ),
        ObjectSpec(
            "bleach_cleanser", "021_bleach_cleanser", 1.131, 0.6,
            _bottle(*bleach[:2], 0.020, 0.185, 0.036, 0.215, 0.036, bleach[2],
                    (0.95, 0.95, 0.95, 1.0), (0.95, 0.45, 0.1, 1.0)),
            bleach,
        ),
        ObjectSpec("mug", "025_mug", 0.118, 0.6, _mug_parts(), mug),
    )


OBJECTS: tuple[ObjectSpec, ...] = _build()


def object_by_name(name: str) -> ObjectSpec:
    """The object called `name` (e.g. "mustard_bottle"); ValueError names the valid ones."""
    for spec in OBJECTS:
        if spec.name == name:
            return spec
    raise ValueError(f"unknown object {name!r}; expected one of {[o.name for o in OBJECTS]}")


__all__ = ["OBJECTS", "IDENTITY", "ObjectSpec", "Part", "convex_hull", "object_by_name"]
