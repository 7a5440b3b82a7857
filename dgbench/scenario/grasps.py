"""Five pre-computed grasps per object, how they are made, and the shipped file.

The paper pre-generates 5 diverse grasps per object with GraspIt!. GraspIt! is not available,
so dgbench makes them by a deterministic procedure (`dgbench.sim.grasp_generation.generate_grasps`):

1. Candidates. Approach directions `a`: top-down, and tilts of 30, 45, 60 and 90 degrees
   from it at azimuths every 30 degrees (never from below: the conveyor is there). For each,
   closing axes `c` perpendicular to `a` every 15 degrees (the gripper is symmetric under a
   half turn), and TCP positions on a grid (5 mm along `a x c`, 2.5 mm along `a`) in the
   plane spanned by them through the object's centre of mass. Along `c` the TCP is centred on the object, so that
   both pads touch at once and the closing does not push it.
2. Geometric filter, against the simulated 2F-85 itself (`sim.grasp_check.measure_gripper`):
   lines along `c` through the pads (shrunk by `PAD_INSET`) must hit the object over at
   least `MIN_PAD_ROWS` of `PAD_ROWS` whole rows in one band, and along each column in one
   band (the pads lie on the object; a fingertip grasp may leave the palm end of a pad free,
   a pad corner may overhang an edge, no pad spans a gap); the surface under each
   pad must be within 7 degrees of parallel to it and touch it over 30 % of its lines
   (antipodal, not on an edge); the closing width must lie in [`MIN_WIDTH`, `MAX_WIDTH`];
   no object point may lie in the volume the open gripper sweeps coming in along `a` from
   infinitely far (the arm is behind it) or that the fingers sweep while closing; and the
   whole gripper must stay `FLOOR` above the platform top, so it clears platform and ground.
3. Cost: the gravity torque about the closing axis (lever arm of the centre of mass), a
   penalty for grasping below the centre of mass, one per pad row off the object, and one
   for each of the 8 neighbouring grid positions that is infeasible (a grasp in the middle
   of its feasible region tolerates pose errors).
4. Selection: farthest-point sampling on the approach direction, starting from the most
   top-down one; among equally far candidates the cheapest. Each pick is checked in
   simulation (`sim.grasp_check.check_grasp`: approach from 6 cm, close, lift 10 cm, hold
   1 s); a failing pick is dropped and the sampling goes on, so all shipped grasps pass.
   Candidates within `MIN_SEPARATION_DEG` of a chosen approach are dropped.

A grasp is the TCP pose in the object frame (see `dgbench.scenario.objects`): TCP x = closing axis,
y = along the pad width, z = approach direction, as in `sim.assets`.

`python -m dgbench.sim.grasp_generation --write` runs the procedure and regenerates
`dgbench/data/grasps.json` (byte-identical on the same platform: step 4 needs the simulator, so
the driver lives in `dgbench.sim`); `load_grasps` reads the shipped file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ..geometry import matrix_to_quat, quat_to_matrix
from .objects import ObjectSpec, Part, convex_hull, object_by_name

FORMAT_VERSION = 1
GRASPS_PER_OBJECT = 5

# Candidate grid.
TILTS_DEG = (0.0, 30.0, 45.0, 60.0, 90.0)  # from top-down
AZIMUTH_STEP_DEG = 30.0
ROLL_STEP_DEG = 15.0
POSITION_STEP = 0.005  # m, TCP grid across the approach axis
DEPTH_STEP = 0.0025  # m, along it: the depth windows between pad coverage and knuckles are narrow

# Geometric filter.
MAX_WIDTH = 0.081  # m: the 2F-85's 85 mm stroke less 2 mm a side
MIN_WIDTH = 0.003  # m
PAD_INSET = 0.002  # m: the pad area that must lie on the object, shrunk on each side
PAD_COLUMNS, PAD_ROWS = 3, 9  # lines sampled across and along each pad (4 mm apart)
MIN_PAD_ROWS = 5  # of PAD_ROWS: over half of the pad's length on the object, in one band
MAX_SLOPE = 0.12  # tan of the largest angle (7 deg) between a pad and the surface under it
CONTACT_TOL, MIN_CONTACT = 0.0015, 0.3  # >= 30 % of the pad's lines within 1.5 mm of the contact
CLEARANCE = 0.003  # m a side: the closing sweep is checked down to width + 2 * CLEARANCE
Z_MARGIN = 0.001  # m: object points must be this far in front of the swept gripper
FLOOR = 0.003  # m: lowest gripper point above the platform top

# Cost weights (cost is in metres of lever arm).
BELOW_COM_WEIGHT = 0.3
NEIGHBOUR_WEIGHT = 0.004  # per infeasible neighbour on the position grid
ROW_WEIGHT = 0.004  # per pad row off the object

# Selection.
# Approach directions of the 5 grasps are pairwise at least this far apart. 45 degrees is the
# most a box allows: the 2F-85 closes only across its thin side, so it can be approached only
# from the half circle above the conveyor in the plane of that side, and five directions
# split a half circle into 45 degree steps at best.
MIN_SEPARATION_DEG = 45.0
MAX_FAILS_PER_DIRECTION = 3
MAX_CHECKS_PER_OBJECT = 40

# Column map of the gripper over its TCP x-y plane (filled by sim.grasp_check).
CELL = 0.001  # m
GRID_X = (-0.10, 0.10, 200)  # start, end, cells
GRID_Y = (-0.06, 0.06, 120)

_DECIMALS = 5  # 10 µm in the file


@dataclass(frozen=True)
class Grasp:
    """A grasp of an object: the TCP pose in the object frame and the expected opening."""

    position: tuple[float, float, float]  # m
    orientation: tuple[float, float, float, float]  # (x, y, z, w): TCP axes in the object frame
    width: float  # m between the pads once closed on the object

    @property
    def approach(self) -> np.ndarray:
        """Unit vector (object frame) along which the gripper moves in: the TCP z axis."""
        return quat_to_matrix(self.orientation)[:, 2]

    @property
    def closing(self) -> np.ndarray:
        """Unit vector (object frame) along which the fingers close: the TCP x axis."""
        return quat_to_matrix(self.orientation)[:, 0]

    def pregrasp_position(self, offset: float) -> np.ndarray:
        """TCP position `offset` m back along the approach axis."""
        return np.asarray(self.position) - offset * self.approach


@dataclass(frozen=True, eq=False)
class GripperModel:
    """The gripper's geometry in its TCP frame at K finger angles (open first), measured
    from the simulated model by `sim.grasp_check.measure_gripper`."""

    angles: np.ndarray  # (K,) rad of finger_joint
    widths: np.ndarray  # (K,) m between the pad faces, decreasing
    pad_centre_z: np.ndarray  # (K,) m, pad centre along the approach axis
    pad_half: tuple[float, float]  # m, half size of a pad along TCP y and z
    vertices: np.ndarray  # (K, V, 3) collision hull vertices of all links
    column_tops: np.ndarray  # (K, GRID_X[2], GRID_Y[2]) highest z occupied above each cell


@dataclass(frozen=True)
class Candidate:
    """A grasp that passed the geometric filter, before the simulation check."""

    grasp: Grasp
    cost: float
    direction: int  # index into the approach directions
    order: int  # generation order, the last tie-break


# --------------------------------------------------------------------------- file


def load_grasps() -> dict[str, tuple[Grasp, ...]]:
    """The shipped grasps, by object name."""
    text = resources.files("dgbench").joinpath("data", "grasps.json").read_text()
    return grasps_from_dict(json.loads(text))


def grasps_from_dict(doc: dict) -> dict[str, tuple[Grasp, ...]]:
    if doc.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"grasps file format {doc.get('format_version')!r}, expected {FORMAT_VERSION}")
    out = {}
    for name, items in doc["objects"].items():
        object_by_name(name)
        grasps = []
        for g in items:
            q = tuple(float(x) for x in g["orientation"])
            if abs(np.linalg.norm(q) - 1.0) > 1e-4:
                raise ValueError(f"{name}: orientation {q} is not a unit quaternion")
            grasps.append(Grasp(tuple(float(x) for x in g["position"]), q, float(g["width"])))
        out[name] = tuple(grasps)
    return out


def grasps_to_dict(grasps: dict[str, tuple[Grasp, ...]]) -> dict:
    """The file's JSON document (values rounded to 10 µm / 1e-5)."""
    return {
        "format_version": FORMAT_VERSION,
        "frame": "TCP pose in the object frame; TCP x = closing axis, y = pad width, z = approach",
        "procedure": _procedure(),
        "objects": {
            name: [
                {
                    "position": [_r(x) for x in g.position],
                    "orientation": [_r(x) for x in g.orientation],
                    "approach": [_r(x) for x in g.approach],
                    "width": _r(g.width),
                }
                for g in items
            ]
            for name, items in grasps.items()
        },
    }


def dumps(doc: dict) -> str:
    """Canonical text of a grasps document (one grasp per line)."""
    lines = ["{"]
    head = {k: v for k, v in doc.items() if k != "objects"}
    for k, v in head.items():
        lines.append(f"  {json.dumps(k)}: {json.dumps(v, sort_keys=True)},")
    lines.append('  "objects": {')
    names = list(doc["objects"])
    for i, name in enumerate(names):
        items = doc["objects"][name]
        lines.append(f"    {json.dumps(name)}: [")
        lines += [f"      {json.dumps(g)}" + ("," if j < len(items) - 1 else "") for j, g in enumerate(items)]
        lines.append("    ]" + ("," if i < len(names) - 1 else ""))
    lines += ["  }", "}"]
    return "\n".join(lines) + "\n"


def _r(x: float) -> float:
    v = round(float(x), _DECIMALS)
    return 0.0 if v == 0 else v


def _procedure() -> dict:
    return {
        "tilts_deg": list(TILTS_DEG),
        "azimuth_step_deg": AZIMUTH_STEP_DEG,
        "roll_step_deg": ROLL_STEP_DEG,
        "position_step": POSITION_STEP,
        "depth_step": DEPTH_STEP,
        "max_width": MAX_WIDTH,
        "min_width": MIN_WIDTH,
        "pad_inset": PAD_INSET,
        "min_pad_rows": [MIN_PAD_ROWS, PAD_ROWS],
        "max_slope": MAX_SLOPE,
        "contact": [CONTACT_TOL, MIN_CONTACT],
        "clearance": CLEARANCE,
        "floor": FLOOR,
        "min_separation_deg": MIN_SEPARATION_DEG,
        "check": "sim.grasp_check.CheckSettings defaults",
    }


# --------------------------------------------------------------------------- generation


def approach_directions() -> np.ndarray:
    """(D, 3) unit approach vectors: top-down first, then by tilt and azimuth."""
    dirs = [(0.0, 0.0, -1.0)]
    for tilt in TILTS_DEG[1:]:
        t = math.radians(tilt)
        for az in np.arange(0.0, 360.0, AZIMUTH_STEP_DEG):
            f = math.radians(az)
            # moving along a: from azimuth f towards the object, and down by the tilt
            dirs.append((-math.cos(f) * math.sin(t), -math.sin(f) * math.sin(t), -math.cos(t)))
    return np.array(dirs)


def candidates(spec: ObjectSpec, model: GripperModel) -> list[Candidate]:
    """All grasps of `spec` that pass the geometric filter, with their costs."""
    com, _ = spec.mass_properties()
    parts = [_PartGeometry(part) for part in spec.parts]
    points = surface_points(spec, 0.003)
    radius = float(np.max(np.linalg.norm(points - com, axis=1))) + 0.02
    # symmetric about the centre of mass: sideways (along a x c), and in depth (along a)
    side = np.arange(-math.ceil(radius / POSITION_STEP), math.ceil(radius / POSITION_STEP) + 1) * POSITION_STEP
    depth = np.arange(-math.ceil(radius / DEPTH_STEP), math.ceil(radius / DEPTH_STEP) + 1) * DEPTH_STEP
    cum_tops = np.maximum.accumulate(model.column_tops, axis=0)
    tip_z = cum_tops.reshape(len(cum_tops), -1).max(axis=1)  # farthest reach, per closing stop
    out: list[Candidate] = []
    for d, a in enumerate(approach_directions()):
        e1 = np.cross([0.0, 0.0, 1.0], a)
        e1 = np.array([1.0, 0.0, 0.0]) if np.linalg.norm(e1) < 1e-9 else e1 / np.linalg.norm(e1)
        e2 = np.cross(a, e1)
        for roll in np.radians(np.arange(0.0, 180.0, ROLL_STEP_DEG)):
            c = math.cos(roll) * e1 + math.sin(roll) * e2
            b = np.cross(a, c)
            rot = np.column_stack([c, b, a])
            found = _grasps_on_grid(parts, points, com, rot, (side, depth), model, cum_tops, tip_z)
            for grasp, cost in found:
                out.append(Candidate(grasp, cost, d, len(out)))
    return out


def select(cands: list[Candidate], check: Callable[[Grasp], bool]) -> list[Grasp]:
    """Farthest-point selection on the approach direction, each pick confirmed by `check`."""
    down = np.array([0.0, 0.0, -1.0])
    alive = list(cands)
    chosen: list[Candidate] = []
    fails: dict[int, int] = {}
    checks = 0
    min_sep = math.radians(MIN_SEPARATION_DEG)
    while len(chosen) < GRASPS_PER_OBJECT and alive and checks < MAX_CHECKS_PER_OBJECT:
        apps = np.array([c.grasp.approach for c in alive])
        if chosen:
            ref = np.array([c.grasp.approach for c in chosen])
            spread = np.min(np.arccos(np.clip(apps @ ref.T, -1, 1)), axis=1)
            key = -np.round(spread, 6)
        else:
            key = np.round(np.arccos(np.clip(apps @ down, -1, 1)), 6)
        pick = min(range(len(alive)), key=lambda i: (key[i], round(alive[i].cost, 9), alive[i].order))
        cand = alive.pop(pick)
        checks += 1
        if check(cand.grasp):
            chosen.append(cand)
            app = cand.grasp.approach
            # (1e-3 rad: the grasps' quaternions are rounded to 1e-5)
            alive = [c for c in alive if math.acos(np.clip(c.grasp.approach @ app, -1, 1)) >= min_sep - 1e-3]
        else:
            fails[cand.direction] = fails.get(cand.direction, 0) + 1
            if fails[cand.direction] >= MAX_FAILS_PER_DIRECTION:
                alive = [c for c in alive if c.direction != cand.direction]
    if len(chosen) < GRASPS_PER_OBJECT:
        raise RuntimeError(f"only {len(chosen)} grasps found after {checks} simulation checks")
    return [c.grasp for c in chosen]


# --------------------------------------------------------------------------- geometry


class _PartGeometry:
    """A part's half-spaces (or cylinder radius and half height), for line clipping."""

    def __init__(self, part: Part):
        self.part = part
        self.rot = part.rotation
        self.pos = np.asarray(part.position, dtype=float)
        if part.shape == "cylinder":
            self.radius, self.half_height = part.size[0] / 2, part.size[2] / 2
        else:
            self.a, self.b = part.half_spaces()
        corners = part.corner_points()
        self.centre = corners.mean(axis=0) @ self.rot.T + self.pos  # of a bounding sphere
        self.reach = float(np.max(np.linalg.norm(corners - corners.mean(axis=0), axis=1))) + 1e-6

    def chords(self, origins: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Entry and exit parameters t of the lines origins + t * direction (lo > hi: miss)."""
        o = (origins - self.pos) @ self.rot
        d = direction @ self.rot
        if self.part.shape == "cylinder":
            return _cylinder_chords(o, d, self.radius, self.half_height)
        den = self.a @ d  # a.(o + t d) <= b  <=>  t (a.d) <= b - a.o
        lo, hi = np.full(len(o), -np.inf), np.full(len(o), np.inf)
        pos, neg, par = den > 1e-12, den < -1e-12, np.abs(den) <= 1e-12
        if pos.any():
            hi = np.min((self.b[pos] - o @ self.a[pos].T) / den[pos], axis=1)
        if neg.any():
            lo = np.max((self.b[neg] - o @ self.a[neg].T) / den[neg], axis=1)
        if par.any():
            blocked = np.any(o @ self.a[par].T > self.b[par], axis=1)
            lo, hi = np.where(blocked, np.inf, lo), np.where(blocked, -np.inf, hi)
        return lo, hi


def _cylinder_chords(o: np.ndarray, d: np.ndarray, r: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    a2 = d[0] ** 2 + d[1] ** 2
    lo, hi = np.full(len(o), -np.inf), np.full(len(o), np.inf)
    if a2 > 1e-12:
        b2 = 2 * (o[:, 0] * d[0] + o[:, 1] * d[1])
        c2 = o[:, 0] ** 2 + o[:, 1] ** 2 - r * r
        disc = b2 * b2 - 4 * a2 * c2
        root = np.sqrt(np.maximum(disc, 0))
        lo = np.where(disc >= 0, (-b2 - root) / (2 * a2), np.inf)
        hi = np.where(disc >= 0, (-b2 + root) / (2 * a2), -np.inf)
    else:
        out = o[:, 0] ** 2 + o[:, 1] ** 2 > r * r
        lo, hi = np.where(out, np.inf, lo), np.where(out, -np.inf, hi)
    if abs(d[2]) > 1e-12:
        t1, t2 = (-h - o[:, 2]) / d[2], (h - o[:, 2]) / d[2]
        lo, hi = np.maximum(lo, np.minimum(t1, t2)), np.minimum(hi, np.maximum(t1, t2))
    else:
        out = np.abs(o[:, 2]) > h
        lo, hi = np.where(out, np.inf, lo), np.where(out, -np.inf, hi)
    return lo, hi


def _object_chords(parts: list[_PartGeometry], origins: np.ndarray, direction: np.ndarray):
    """Hull of all parts' chords on each line: (hit, lo, hi). Lines that miss a part's
    bounding sphere skip its clipping."""
    lo, hi = np.full(len(origins), np.inf), np.full(len(origins), -np.inf)
    for part in parts:
        rel = origins - part.centre
        along = rel @ direction
        near = np.flatnonzero(np.einsum("ij,ij->i", rel, rel) - along * along <= part.reach**2)
        if len(near) == 0:
            continue
        plo, phi = part.chords(origins[near], direction)
        hit = plo <= phi
        lo[near] = np.where(hit, np.minimum(lo[near], plo), lo[near])
        hi[near] = np.where(hit, np.maximum(hi[near], phi), hi[near])
    return lo <= hi, lo, hi


def _pad_offsets(model: GripperModel) -> np.ndarray:
    """(L, 2) sample (y, z-from-pad-centre) points over the inset pad, column-major:
    PAD_COLUMNS across its width, PAD_ROWS along its length (the approach axis)."""
    hy, hz = model.pad_half[0] - PAD_INSET, model.pad_half[1] - PAD_INSET
    return np.array(
        [(y, z) for y in np.linspace(-hy, hy, PAD_COLUMNS) for z in np.linspace(-hz, hz, PAD_ROWS)]
    )


def _bands(hit: np.ndarray) -> np.ndarray:
    """Number of separate runs of True along the last axis."""
    pad = np.zeros(hit.shape[:-1] + (1,), dtype=int)
    return np.sum(np.diff(np.concatenate([pad, hit.astype(int), pad], axis=-1), axis=-1) == 1, axis=-1)


def _surface_slope(offsets: np.ndarray, height: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Tangent of the angle between the pad and the plane fitted (least squares, over the
    lines that hit) to the object's outermost points under it; `height` (K, L) along c."""
    x = np.c_[np.ones(len(offsets)), offsets]  # (L, 3): 1, y, z
    w = mask.astype(float)
    h = np.where(mask, height, 0.0)
    lhs = np.einsum("kl,li,lj->kij", w, x, x) + 1e-12 * np.eye(3)
    rhs = np.einsum("kl,li->ki", w * h, x)
    coef = np.linalg.solve(lhs, rhs[..., None])[..., 0]
    return np.hypot(coef[:, 1], coef[:, 2])


def _pad_z(model: GripperModel, width: np.ndarray) -> np.ndarray:
    return np.interp(width, model.widths[::-1], model.pad_centre_z[::-1])


def _grasps_on_grid(parts, points, com, rot, steps, model, cum_tops, tip_z) -> list[tuple[Grasp, float]]:
    """Feasible grasps with TCP axes `rot` on the (b, a) position grid through `com`;
    `steps` = (offsets along b, offsets along a)."""
    c, b, a = rot[:, 0], rot[:, 1], rot[:, 2]
    vv, ss = np.meshgrid(*steps, indexing="ij")
    base = com + vv.reshape(-1, 1) * b + ss.reshape(-1, 1) * a  # (G, 3), TCP before centring
    # 1) Prefilter. The whole pad rows on the object span over 16.75 mm of the approach axis
    # around the pad centre, which moves 14 mm along it while closing: so the centre line at
    # the lowest or at the highest pad height hits the object, no wider than MAX_WIDTH.
    heights = np.array([model.pad_centre_z.min(), model.pad_centre_z.max()])
    hit, lo, hi = _object_chords(parts, (base[:, None, :] + heights[:, None] * a).reshape(-1, 3), c)
    hit, lo, hi = hit.reshape(-1, 2), lo.reshape(-1, 2), hi.reshape(-1, 2)
    lo, hi = np.where(hit, lo, np.inf).min(axis=1), np.where(hit, hi, -np.inf).max(axis=1)
    keep = np.flatnonzero(hit.any(axis=1) & (hi - lo <= MAX_WIDTH))
    if len(keep) == 0:
        return []
    # 2) Lines through the pads (PAD_COLUMNS across, PAD_ROWS along the approach).
    offsets = _pad_offsets(model)
    width = hi[keep] - lo[keep]
    for _ in range(2):  # the pads' height depends on the width they close to
        zc = _pad_z(model, width)
        o = base[keep, None, :] + offsets[None, :, 0, None] * b + (zc[:, None, None] + offsets[None, :, 1, None]) * a
        line_hit, lo_l, hi_l = _object_chords(parts, o.reshape(-1, 3), c)
        line_hit = line_hit.reshape(len(keep), -1)
        lo_l = np.where(line_hit, lo_l.reshape(len(keep), -1), np.inf)
        hi_l = np.where(line_hit, hi_l.reshape(len(keep), -1), -np.inf)
        lo_k, hi_k = lo_l.min(axis=1), hi_l.max(axis=1)
        width = np.where(line_hit.any(axis=1), hi_k - lo_k, 0.0)
    rows = line_hit.reshape(len(keep), PAD_COLUMNS, PAD_ROWS)
    row_hit = rows.all(axis=1)  # rows wholly on the object
    n_rows = row_hit.sum(axis=1)
    # Whole rows in one band of MIN_PAD_ROWS or more; each column on the object in one band
    # too (no pad over a gap; a corner of the pad may hang over an edge of the object).
    covered = (_bands(row_hit) == 1) & (n_rows >= MIN_PAD_ROWS) & np.all(_bands(rows) == 1, axis=1)
    # Antipodal: the object's surface under each pad is near parallel to it.
    slope = np.maximum(_surface_slope(offsets, hi_l, line_hit), _surface_slope(offsets, -lo_l, line_hit))
    # ... and touches it over a good part of the pad, not along one edge.
    n_hit = np.maximum(line_hit.sum(axis=1), 1)
    touch_hi = np.sum(line_hit & (hi_k[:, None] - hi_l <= CONTACT_TOL), axis=1) / n_hit
    touch_lo = np.sum(line_hit & (lo_l - lo_k[:, None] <= CONTACT_TOL), axis=1) / n_hit
    touching = np.minimum(touch_hi, touch_lo) >= MIN_CONTACT
    ok = covered & touching & (slope <= MAX_SLOPE) & (width >= MIN_WIDTH) & (width <= MAX_WIDTH)
    if not ok.any():
        return []
    feasible = np.zeros(len(base), dtype=bool)
    results: dict[int, tuple[np.ndarray, float, int]] = {}
    local_points = points @ rot  # object points in TCP axes, before subtracting the TCP
    lowest = np.minimum.accumulate(np.min(model.vertices @ rot[2], axis=1))  # per closing stop
    for i, w, centre, nr in zip(keep[ok], width[ok], ((lo_k + hi_k) / 2)[ok], n_rows[ok]):
        tcp = base[i] + centre * c
        if _collides(tcp, rot, w, local_points, lowest, tip_z, model, cum_tops):
            continue
        feasible[i] = True
        results[i] = (tcp, w, int(nr))
    if not results:
        return []
    grid = feasible.reshape(len(steps[0]), len(steps[1]))
    padded = np.pad(grid, 1)
    neighbours = sum(
        np.roll(np.roll(padded, dx, 0), dy, 1)[1:-1, 1:-1].astype(int)
        for dx in (-1, 0, 1)
        for dy in (-1, 0, 1)
        if dx or dy
    ).ravel()
    quat = tuple(float(x) for x in matrix_to_quat(rot))
    out = []
    for i, (tcp, w, nr) in results.items():
        lever = abs(np.dot(np.cross(com - tcp, [0.0, 0.0, 1.0]), c))
        below = max(0.0, com[2] - tcp[2])
        cost = lever + BELOW_COM_WEIGHT * below + NEIGHBOUR_WEIGHT * (8 - neighbours[i]) + ROW_WEIGHT * (PAD_ROWS - nr)
        # Rounded as in the file, so that the grasp checked in simulation is the one shipped.
        grasp = Grasp(tuple(_r(x) for x in tcp), tuple(_r(x) for x in quat), _r(w))
        out.append((grasp, float(cost)))
    return out


def _collides(tcp, rot, width, local_points, lowest, tip_z, model, cum_tops) -> bool:
    """Whether the gripper, coming in along its z and closing to `width` + clearance,
    meets an object point or dips below `FLOOR`. `local_points` = points @ rot, `lowest`
    = lowest gripper vertex (object z, relative to the TCP) when stopping at each angle."""
    wider = np.flatnonzero(model.widths >= width + 2 * CLEARANCE)
    k = int(wider[-1]) if len(wider) else 0
    if tcp[2] + lowest[k] < FLOOR:
        return True
    shift = tcp @ rot
    z = local_points[:, 2] - shift[2]
    near = np.flatnonzero(z <= tip_z[k] + Z_MARGIN)  # points beyond the fingertips are clear
    if len(near) == 0:
        return False
    ix = np.floor((local_points[near, 0] - shift[0] - GRID_X[0]) / CELL).astype(int)
    iy = np.floor((local_points[near, 1] - shift[1] - GRID_Y[0]) / CELL).astype(int)
    inside = (ix >= 0) & (ix < GRID_X[2]) & (iy >= 0) & (iy < GRID_Y[2])
    tops = cum_tops[k][ix[inside], iy[inside]]
    return bool(np.any(z[near][inside] <= tops + Z_MARGIN))


def surface_points(spec: ObjectSpec, spacing: float) -> np.ndarray:
    """Points on the surface of every part (object frame), at most `spacing` apart."""
    pts = []
    for part in spec.parts:
        verts, tris = _part_triangles(part)
        world = verts @ part.rotation.T + part.position
        for tri in world[tris]:
            n = max(1, math.ceil(max(np.linalg.norm(tri[i] - tri[i - 1]) for i in range(3)) / spacing))
            i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
            m = i + j <= n
            u, v = i[m] / n, j[m] / n
            pts.append(tri[0] + u[:, None] * (tri[1] - tri[0]) + v[:, None] * (tri[2] - tri[0]))
    return np.unique(np.round(np.vstack(pts), 6), axis=0)


def _part_triangles(part: Part) -> tuple[np.ndarray, np.ndarray]:
    """A triangle mesh of the part in its own frame (cylinders as 48-gon prisms)."""
    if part.shape == "mesh":
        return part.mesh()
    if part.shape == "box":
        verts = part.corner_points()
        return verts, convex_hull(verts)[2]
    n = 48
    t = np.arange(n) * 2 * math.pi / n
    r, h = part.size[0] / 2, part.size[2] / 2
    ring = np.c_[r * np.cos(t), r * np.sin(t)]
    verts = np.vstack([np.c_[ring, np.full(n, -h)], np.c_[ring, np.full(n, h)], [[0, 0, -h], [0, 0, h]]])
    k, k1 = np.arange(n), (np.arange(n) + 1) % n
    tris = np.vstack([
        np.c_[k, k1, k + n], np.c_[k1, k1 + n, k + n],  # side
        np.c_[np.full(n, 2 * n), k1, k], np.c_[np.full(n, 2 * n + 1), k + n, k1 + n],  # ends
    ])
    return verts, tris


def data_path() -> Path:
    """The shipped file in the source tree (what `python -m dgbench.sim.grasp_generation --write` writes)."""
    return Path(__file__).resolve().parents[1] / "data" / "grasps.json"
