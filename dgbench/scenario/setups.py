"""The paper's experimental setups as seeded generators (Sec. "Experimental Setups").

Every trial is drawn from its own seed, so trial k of a suite can be regenerated alone and
the suite is the same whatever order or process generates it. Placement needs to know whether
the robot collides with an obstacle; that comes from a `RobotChecker` callback (the simulator
provides one), which keeps this module free of PyBullet.

Layouts:

- ``blocks``: n cuboids with sides U[5, 15] cm and uniformly random orientation, centred
  uniformly in a cuboid region aligned with the trajectory (its bounding box together with the
  robot base, widened by ``REGION_MARGIN``, heights ``REGION_Z``), never touching the protected
  corridor, the base column or the robot in its start configuration.
- ``household``: a top shelf whose underside is at U[40, 60] cm over the whole path, and two
  side shelves (vertical boards, ground to top shelf) between the robot and the path that leave
  a gap of length U[45, 85] cm around the path's middle: reachable in the middle, blocked at the
  start and end. Boards are ``BOARD`` thick.
- ``cluttered``: circular path, a ring-shaped top shelf over it made of 15 identical trapezoid
  parts (inner and outer radius r -+ 15 cm, underside at U[40, 60] cm), and 5 cylinder pillars
  from the ground to the shelf (radius U[3, 5] cm) beside the path, 60 % on the robot's side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..geometry import random_quat, yaw_quat
from ..seeding import eval_seed, rng_for, train_seed
from .exclusion import CORRIDOR_HALF_WIDTH, CORRIDOR_HEIGHT, hits_base, hits_corridor
from .format import Scenario, Trial
from .obstacle import Obstacle
from .trajectory import SPACING, Trajectory, TrajectoryParams, sample_params

#: Is the robot at configuration q free of these obstacles (and of itself and the ground)?
RobotChecker = Callable[[Sequence[float], Sequence[Obstacle]], bool]

SUITE_SEED = 2026
HIDDEN_SEED = "hidden"  # a hidden suite's header in place of its seed
SEED_FILE = "SEED"  # beside a hidden suite's files: its seed, readable by the owner only
N_TRIALS = 2000
CONVEYOR_TOP = 0.01  # m: top surface of the conveyor platform, where the target stands
REGION_MARGIN = 0.10  # m around the trajectory and base
REGION_Z = (0.05, 0.60)  # m: heights of block centres
BLOCK_SIDE = (0.05, 0.15)  # m
BOARD = 0.02  # m: shelf board thickness
SHELF_HEIGHT = (0.40, 0.60)  # m: underside of a top shelf
SHELF_GAP = (0.45, 0.85)  # m: household's free middle space
RING_HALF_DEPTH = 0.15  # m: ring shelf extends r -+ this
RING_PARTS = 15
PILLAR_RADIUS = (0.03, 0.05)  # m
PILLARS = 5
HOME = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
START_SPREAD = 0.6  # rad around HOME for joints 2-6; the base joint is uniform
MAX_ATTEMPTS = 2000


@dataclass(frozen=True)
class SetupSpec:
    name: str
    layout: str  # blocks | household | cluttered
    kinds: tuple[str, ...]
    obstacles: tuple[int, int] = (0, 0)  # inclusive range of block counts (blocks layout)
    n_trials: int = N_TRIALS
    description: str = ""
    params: dict = field(default_factory=dict)

    def generator_record(self, suite_seed: int, n_trials: int, hidden: bool = False) -> dict:
        """What a scenario file records about how it was made; a hidden suite's seed is not
        written in its file (`HIDDEN_SEED` stands there) but in the folder's `SEED_FILE`."""
        return {
            "seed": HIDDEN_SEED if hidden else suite_seed,
            "layout": self.layout,
            "kinds": list(self.kinds),
            "obstacles": list(self.obstacles),
            "n_trials": n_trials,
        }

    def check_trial(self, t: Trial) -> list[tuple[str, str]]:
        """Setup-specific limits (beyond the trajectory ranges checked on parsing)."""
        from .objects import OBJECTS

        names = [o.name for o in OBJECTS]
        out = []
        if t.object not in names:
            out.append(("object", f"unknown object {t.object!r}; expected one of {names}"))
        if t.trajectory.kind not in self.kinds:
            out.append(("trajectory.kind", f"{t.trajectory.kind!r} is not used in {self.name} (only {self.kinds})"))
        obs = t.obstacles
        if self.layout == "blocks":
            lo, hi = self.obstacles
            if not lo <= len(obs) <= hi:
                out.append(("obstacles", f"{len(obs)} obstacles, {self.name} has {lo}-{hi}"))
            for k, o in enumerate(obs):
                if o.shape != "box":
                    out.append((f"obstacles[{k}].shape", f"{o.shape!r}, {self.name} has boxes only"))
                elif not all(BLOCK_SIDE[0] - 1e-9 <= s <= BLOCK_SIDE[1] + 1e-9 for s in o.size):
                    out.append((f"obstacles[{k}].size", f"{o.size} outside [{BLOCK_SIDE[0]}, {BLOCK_SIDE[1]}] m"))
        elif self.layout == "household":
            if len(obs) != 3 or any(o.shape != "box" for o in obs):
                out.append(("obstacles", "household has 3 boxes: a top shelf and two side shelves"))
            else:
                under = obs[0].position[2] - obs[0].size[2] / 2
                if not SHELF_HEIGHT[0] - 1e-6 <= under <= SHELF_HEIGHT[1] + 1e-6:
                    out.append(("obstacles[0].position", f"top shelf underside at {under:.3f} m, outside {SHELF_HEIGHT}"))
                gap = _household_gap(t.trajectory, obs[1], obs[2])
                if not SHELF_GAP[0] - 1e-6 <= gap <= SHELF_GAP[1] + 1e-6:
                    out.append(("obstacles[1].position", f"side shelves leave a {gap:.3f} m gap, outside {SHELF_GAP}"))
        elif self.layout == "cluttered":
            shapes = sorted(o.shape for o in obs)
            if shapes != ["cylinder"] * PILLARS + ["trapezoid"] * RING_PARTS:
                out.append(("obstacles", f"cluttered_household has {PILLARS} cylinders and {RING_PARTS} trapezoids"))
        return out


def _setups() -> dict[str, SetupSpec]:
    blocks_kinds = ("linear", "sinusoidal", "rectangular", "circular")
    specs = [
        SetupSpec("blocks_3_6", "blocks", blocks_kinds, (3, 6), description="3-6 random blocks (training setup)"),
        SetupSpec("blocks_7_9", "blocks", blocks_kinds, (7, 9), description="7-9 random blocks"),
        SetupSpec("household", "household", ("linear", "sinusoidal", "rectangular"), description="top shelf and two side shelves"),
        SetupSpec("cluttered_household", "cluttered", ("circular",), description="ring shelf of 15 trapezoids and 5 pillars"),
    ]
    specs += [
        SetupSpec(f"blocks_{n}", "blocks", blocks_kinds, (n, n), description=f"obstacle sweep: exactly {n} blocks")
        for n in range(10)
    ]
    return {s.name: s for s in specs}


SETUPS: dict[str, SetupSpec] = _setups()
MAIN_SETUPS = ("blocks_3_6", "blocks_7_9", "household", "cluttered_household")


# ---------------------------------------------------------------- generation


def generate_suite(spec: SetupSpec, checker: RobotChecker, suite_seed: int = SUITE_SEED, n_trials: int | None = None, progress=None) -> Scenario:
    """The frozen suite of a setup; trial k depends only on (setup, suite_seed, k)."""
    trials = []
    n_trials = spec.n_trials if n_trials is None else n_trials
    for k in range(n_trials):
        trials.append(generate_trial(spec, k, eval_seed(spec.name, suite_seed, k), checker))
        if progress is not None:
            progress()
    return Scenario(spec.name, spec.generator_record(suite_seed, n_trials), tuple(trials)).with_checksum()


def training_trial(spec: SetupSpec, index: int, checker: RobotChecker) -> Trial:
    """A training scene: same distribution as the setup, from the disjoint training seed space."""
    return generate_trial(spec, index, train_seed(spec.name, index), checker)


def generate_trial(spec: SetupSpec, trial_id: int, seed: int, checker: RobotChecker) -> Trial:
    from .objects import OBJECTS

    rng = rng_for(seed, "scene")
    for _ in range(100):  # a scene whose pieces cannot be placed is redrawn whole
        kind = spec.kinds[int(rng.integers(len(spec.kinds)))]
        params = _rounded_params(sample_params(kind, rng))
        obj = OBJECTS[int(rng.integers(len(OBJECTS)))].name
        yaw = round(float(rng.uniform(-math.pi, math.pi)), 5)
        traj = Trajectory(params, CONVEYOR_TOP)
        target_zone = _target_zone(traj)
        if spec.layout == "blocks":
            structure: list[Obstacle] = []
        elif spec.layout == "household":
            structure = _household(params, rng)
        else:
            structure = _ring_shelf(params, rng)
        start = _sample_start(rng, checker, structure + [target_zone])
        if start is None:
            continue
        if spec.layout == "blocks":
            n = int(rng.integers(spec.obstacles[0], spec.obstacles[1] + 1))
            extra = _place(rng, n, lambda: _random_block(rng, traj), traj, start, checker)
        elif spec.layout == "cluttered":
            extra = _place(rng, PILLARS, lambda: _pillar(rng, params, structure[0]), traj, start, checker, separate=True)
        else:
            extra = []
        if extra is None:
            continue
        return Trial(trial_id, seed, obj, yaw, params, tuple(structure + extra), tuple(start))
    raise RuntimeError(f"{spec.name}: could not build trial {trial_id} in 100 redraws")


def _target_zone(traj: Trajectory) -> Obstacle:
    """The corridor's cross-section at the path start: where the target and platform stand."""
    p0 = traj.position(0.0)
    w = 2 * CORRIDOR_HALF_WIDTH
    return Obstacle("box", (float(p0[0]), float(p0[1]), CORRIDOR_HEIGHT / 2), yaw_quat(float(traj.heading(0.0))), (w, w, CORRIDOR_HEIGHT))


def _sample_start(rng, checker: RobotChecker, obstacles: list[Obstacle]):
    for _ in range(MAX_ATTEMPTS):
        q = np.array(HOME) + rng.uniform(-START_SPREAD, START_SPREAD, 6)
        q[0] = rng.uniform(-math.pi, math.pi)
        q = np.round(q, 5)  # the stored value is the checked value
        if checker(q, obstacles):
            return [float(v) for v in q]
    return None


def _place(rng, n: int, draw, traj: Trajectory, start, checker: RobotChecker, separate: bool = False):
    placed: list[Obstacle] = []
    # Every 10th point of the dense path; the widened corridor covers the chords' sag.
    path, slack = traj.points[::10], 10 * SPACING
    for _ in range(MAX_ATTEMPTS):
        if len(placed) == n:
            break
        o = draw()
        if hits_corridor(o, path, CORRIDOR_HALF_WIDTH + slack) or hits_base(o):
            continue
        if separate and any(np.hypot(o.position[0] - p.position[0], o.position[1] - p.position[1]) < (o.size[0] + p.size[0]) / 2 + 0.02 for p in placed):
            continue
        if not checker(start, [o]):
            continue
        placed.append(o)
    return placed if len(placed) == n else None


def _frame(params: TrajectoryParams) -> np.ndarray:
    """Rotation taking the trajectory-aligned frame (x from base to the path middle) to world."""
    th = math.radians(params.theta)
    return np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])


def _rounded(o: Obstacle) -> Obstacle:
    """The obstacle as it will be stored, so that every check sees the stored values."""
    r = lambda v: tuple(round(float(x), 5) for x in v)  # noqa: E731
    q = np.asarray(o.orientation, float)
    return Obstacle(o.shape, r(o.position), r(q / np.linalg.norm(q)), r(o.size), round(float(o.narrow_width), 5))


def _rounded_params(p: TrajectoryParams) -> TrajectoryParams:
    r = lambda x: round(x, 5)  # noqa: E731
    return TrajectoryParams(p.kind, r(p.theta), r(p.r), r(p.length), p.direction, r(p.speed))


def _random_block(rng, traj: Trajectory) -> Obstacle:
    rot = _frame(traj.params)
    local = np.vstack([traj.points[:, :2] @ rot, [[0.0, 0.0]]])  # world -> aligned frame
    lo, hi = local.min(axis=0) - REGION_MARGIN, local.max(axis=0) + REGION_MARGIN
    size = rng.uniform(*BLOCK_SIDE, 3)
    quat = random_quat(rng)
    xy = rot @ rng.uniform(lo, hi)
    z = rng.uniform(*REGION_Z)
    return _rounded(Obstacle("box", (xy[0], xy[1], z), tuple(quat), tuple(size)))


def _household(params: TrajectoryParams, rng) -> list[Obstacle]:
    """Top shelf, then the two side shelves (start side first in the aligned frame's -y)."""
    rot = _frame(params)
    yaw = math.radians(params.theta)
    h = float(rng.uniform(*SHELF_HEIGHT))
    gap = float(rng.uniform(*SHELF_GAP))
    amp = params.lateral_amplitude
    half_l = params.length / 2 + REGION_MARGIN
    front = params.r - amp - CORRIDOR_HALF_WIDTH - 0.005  # robot-side face of the side boards
    back = params.r + amp + CORRIDOR_HALF_WIDTH + 0.05
    near = front - BOARD
    top_c = rot @ np.array([(near + back) / 2, 0.0])
    top = Obstacle("box", (top_c[0], top_c[1], h + BOARD / 2), yaw_quat(yaw), (back - near, 2 * half_l, BOARD))
    sides = []
    for sign in (-1, 1):
        y0, y1 = sign * gap / 2, sign * half_l
        c = rot @ np.array([front - BOARD / 2, (y0 + y1) / 2])
        sides.append(Obstacle("box", (c[0], c[1], h / 2), yaw_quat(yaw), (BOARD, abs(y1 - y0), h)))
    return [_rounded(o) for o in [top] + sides]


def _household_gap(params: TrajectoryParams, a: Obstacle, b: Obstacle) -> float:
    """Free length between the two side shelves, measured along the baseline."""
    rot = _frame(params)
    ya = (rot.T @ np.array(a.position[:2]))[1]
    yb = (rot.T @ np.array(b.position[:2]))[1]
    return abs(ya - yb) - (a.size[1] + b.size[1]) / 2


def _ring_shelf(params: TrajectoryParams, rng) -> list[Obstacle]:
    h = float(rng.uniform(*SHELF_HEIGHT))
    r_in, r_out = params.r - RING_HALF_DEPTH, params.r + RING_HALF_DEPTH
    half = math.pi / RING_PARTS
    depth = (r_out - r_in) * math.cos(half)
    centre_r = (r_in + r_out) / 2 * math.cos(half)
    wide, narrow = 2 * r_out * math.sin(half), 2 * r_in * math.sin(half)
    parts = []
    for k in range(RING_PARTS):
        a = math.radians(params.theta) + 2 * half * k
        # local +y (the wide edge) points radially outwards
        parts.append(
            Obstacle("trapezoid", (centre_r * math.cos(a), centre_r * math.sin(a), h + BOARD / 2), yaw_quat(a - math.pi / 2), (wide, depth, BOARD), narrow)
        )
    return [_rounded(o) for o in parts]


def _pillar(rng, params: TrajectoryParams, shelf_part: Obstacle) -> Obstacle:
    """A cylinder from the ground to the ring shelf's underside, beside the path."""
    top = shelf_part.position[2] - shelf_part.size[2] / 2
    radius = float(rng.uniform(*PILLAR_RADIUS))
    span = params.length / params.r  # rad covered by the path
    a = math.radians(params.theta) + rng.uniform(-span / 2 - 0.17, span / 2 + 0.17)
    off = CORRIDOR_HALF_WIDTH + radius + rng.uniform(0.02, 0.20)
    rr = params.r - off if rng.uniform() < 0.6 else params.r + off
    return _rounded(Obstacle("cylinder", (rr * math.cos(a), rr * math.sin(a), top / 2), (0.0, 0.0, 0.0, 1.0), (2 * radius, 2 * radius, top)))
