"""Conveyor trajectories: the paper's four path types (Appendix, "Trajectories and Objects").

Every path lies in the ground plane and is parameterised by

- ``theta``: the counter-clockwise angle (degrees, from the world +x axis at the robot base) of
  the trajectory's middle point,
- ``r``: the distance (m) from the robot base to the trajectory's straight baseline (linear,
  sinusoidal, rectangular) or the radius of the arc around the base (circular),
- ``length``: the straight distance (m) from start to end (linear, sinusoidal, rectangular) or
  the arc length (circular),
- ``direction``: +1 moves counter-clockwise around the robot base, -1 clockwise,
- ``speed``: the constant speed (m/s) along the path.

Shapes, in a frame whose x axis points from the base to the middle of the trajectory:
the baseline is the segment x = r, y in [-l/2, l/2]. Sinusoidal adds a lateral offset
``WAVE_AMPLITUDE * sin(2 pi y' / WAVELENGTH)`` (y' measured from the start), rectangular a
square wave of the same amplitude and wavelength whose corners are rounded with radius
``CORNER_RADIUS`` (so the velocity stays continuous and the target is not jerked off the
conveyor); both start and end on the baseline, so ``length`` is exactly start-to-end.
Circular is the arc of radius r around the base, of arc length l, centred on angle theta.

The path is sampled densely (``SPACING``) and interpolated linearly in arc length, so the speed
is exactly constant. The conveyor platform keeps a constant heading on the first three types
(it translates) and turns with the tangent on the circle (a carousel).
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..geometry import yaw_quat

KINDS = ("linear", "sinusoidal", "rectangular", "circular")

#: Parameter ranges of the paper's Appendix table; v in m/s.
RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "linear": {"theta": (0.0, 360.0), "r": (0.35, 0.65), "length": (1.0, 1.0), "speed": (0.02, 0.06)},
    "sinusoidal": {"theta": (0.0, 360.0), "r": (0.35, 0.65), "length": (1.0, 1.0), "speed": (0.02, 0.06)},
    "rectangular": {"theta": (0.0, 360.0), "r": (0.35, 0.65), "length": (1.0, 1.0), "speed": (0.02, 0.06)},
    "circular": {"theta": (0.0, 360.0), "r": (0.65, 0.9), "length": (1.5, 1.5), "speed": (0.05, 0.10)},
}

WAVE_AMPLITUDE = 0.08  # m, lateral offset of sinusoidal and rectangular paths
WAVELENGTH = 0.5  # m, two periods over the 1 m paths
CORNER_RADIUS = 0.02  # m, rounding of the rectangular path's corners
SPACING = 0.0005  # m between samples of the dense polyline


@dataclass(frozen=True)
class TrajectoryParams:
    """The parameters of one conveyor path, as stored in a scenario file."""

    kind: str
    theta: float  # degrees
    r: float  # m
    length: float  # m
    direction: int  # +1 counter-clockwise, -1 clockwise
    speed: float  # m/s

    def validate(self) -> list[tuple[str, str]]:
        """Problems as (field, message); empty when the parameters are in the paper's ranges."""
        if self.kind not in KINDS:
            return [("kind", f"unknown trajectory type {self.kind!r}; expected one of {KINDS}")]
        problems = []
        for name, (lo, hi) in RANGES[self.kind].items():
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not np.isfinite(value):
                problems.append((name, f"{value!r} is not a finite number"))
            elif not (lo - 1e-9 <= value <= hi + 1e-9):
                problems.append((name, f"{value} outside [{lo}, {hi}] for {self.kind}"))
        if self.direction not in (1, -1):
            problems.append(("direction", f"{self.direction!r} is not +1 or -1"))
        return problems

    @property
    def lateral_amplitude(self) -> float:
        """How far the path strays from its baseline (m)."""
        return WAVE_AMPLITUDE if self.kind in ("sinusoidal", "rectangular") else 0.0


def sample_params(kind: str, rng: np.random.Generator) -> TrajectoryParams:
    """Draws parameters uniformly from the paper's ranges (direction +-1 with equal odds)."""
    rg = RANGES[kind]
    return TrajectoryParams(
        kind=kind,
        theta=float(rng.uniform(*rg["theta"])),
        r=float(rng.uniform(*rg["r"])),
        length=float(rg["length"][0]),
        direction=int(rng.choice((1, -1))),
        speed=float(rng.uniform(*rg["speed"])),
    )


def _local_curve(p: TrajectoryParams) -> np.ndarray:
    """Dense (n, 2) points of the path in the frame of the module docstring, start to end,
    before the direction is applied (always from y = -l/2 to +l/2, or counter-clockwise)."""
    if p.kind == "circular":
        half = p.length / p.r / 2
        n = int(np.ceil(p.length / SPACING)) + 1
        a = np.linspace(-half, half, n)
        return np.stack([p.r * np.cos(a), p.r * np.sin(a)], axis=1)
    if p.kind == "linear":
        n = int(np.ceil(p.length / SPACING)) + 1
        y = np.linspace(-p.length / 2, p.length / 2, n)
        return np.stack([np.full(n, p.r), y], axis=1)
    if p.kind == "sinusoidal":
        # Oversample in y, then resample uniformly in arc length below.
        n = int(np.ceil(p.length / SPACING)) * 2 + 1
        yp = np.linspace(0.0, p.length, n)
        x = p.r + WAVE_AMPLITUDE * np.sin(2 * np.pi * yp / WAVELENGTH)
        return np.stack([x, yp - p.length / 2], axis=1)
    return _rounded_polyline(_square_wave_vertices(p), CORNER_RADIUS)


def _square_wave_vertices(p: TrajectoryParams) -> np.ndarray:
    """Corners of the rectangular path: out by +A, along, across by -2A, along, back by +A, ..."""
    a, half_wave = WAVE_AMPLITUDE, WAVELENGTH / 2
    n_half = int(round(p.length / half_wave))
    y0 = -p.length / 2
    pts = [(p.r, y0), (p.r + a, y0)]
    side = 1
    for k in range(n_half):
        y = y0 + (k + 1) * half_wave
        pts.append((p.r + side * a, y))
        side = -side
        pts.append((p.r + side * a, y) if k < n_half - 1 else (p.r, y))
    return np.array(pts)


def _rounded_polyline(vertices: np.ndarray, radius: float) -> np.ndarray:
    """Densely sampled polyline whose interior corners are replaced by tangent circular arcs."""
    out = [vertices[0][None]]
    start = vertices[0]
    for i in range(1, len(vertices) - 1):
        prev, corner, nxt = vertices[i - 1], vertices[i], vertices[i + 1]
        u_in = (corner - prev) / np.linalg.norm(corner - prev)
        u_out = (nxt - corner) / np.linalg.norm(nxt - corner)
        turn = np.arccos(np.clip(u_in @ u_out, -1.0, 1.0))
        cut = radius * np.tan(turn / 2)  # distance from the corner to each tangent point
        p_in, p_out = corner - u_in * cut, corner + u_out * cut
        out.append(_segment(start, p_in))
        normal = np.array([-u_in[1], u_in[0]]) * np.sign(u_in[0] * u_out[1] - u_in[1] * u_out[0])
        centre = p_in + normal * radius
        a0 = np.arctan2(*(p_in - centre)[::-1])
        a1 = np.arctan2(*(p_out - centre)[::-1])
        da = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
        n = max(int(np.ceil(abs(da) * radius / SPACING)), 2)
        ang = a0 + da * np.linspace(0.0, 1.0, n)[1:]
        out.append(centre + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1))
        start = p_out
    out.append(_segment(start, vertices[-1]))
    return np.concatenate(out)


def _segment(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Points from a (exclusive) to b (inclusive) at about SPACING."""
    n = max(int(np.ceil(np.linalg.norm(b - a) / SPACING)), 1)
    return a + (b - a) * np.linspace(0.0, 1.0, n + 1)[1:, None]


def _segment_of(xp: list[float], x: float) -> int:
    """np.interp's segment for x: the j with xp[j] <= x < xp[j + 1], -1 below xp[0], and
    len(xp) - 1 at or beyond the last point (where np.interp answers the last value)."""
    return bisect_right(xp, x) - 1


def _interp1(x: float, j: int, xp: list[float], fp: list[float]) -> float:
    """``np.interp(x, xp, fp)`` for one x in segment j (`_segment_of`), term for term as numpy's
    C loop computes it (slope, then slope * (x - xp[j]) + fp[j]; its NaN fallbacks included),
    so the value is the same to the bit (`tests/test_trajectory.py` checks it)."""
    if x != x:
        return x
    if j < 0:
        return fp[0]
    if j >= len(xp) - 1:
        return fp[-1]
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    out = slope * (x - xp[j]) + fp[j]
    if out != out:
        out = slope * (x - xp[j + 1]) + fp[j + 1]
        if out != out and fp[j] == fp[j + 1]:
            out = fp[j]
    return out


class Trajectory:
    """A conveyor path with constant speed: position, velocity and heading at any time.

    Times before 0 clamp to the start and times after ``duration`` to the end, where the
    conveyor stops; ``finished(t)`` tells which.
    """

    def __init__(self, params: TrajectoryParams, height: float = 0.0):
        self.params = params
        self.height = height
        local = _local_curve(params)
        if params.direction < 0:
            local = local[::-1]
        th = np.deg2rad(params.theta)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        raw = local @ rot.T
        seg = np.linalg.norm(np.diff(raw, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        keep = np.concatenate([[True], seg > 1e-12])
        self._s, self._xy = s[keep], raw[keep]
        # contiguous columns: np.interp would copy a strided column on every call (per physics step)
        self._x, self._y = np.ascontiguousarray(self._xy[:, 0]), np.ascontiguousarray(self._xy[:, 1])
        self.path_length = float(self._s[-1])
        self.duration = self.path_length / params.speed
        tangent = np.gradient(self._xy, axis=0, edge_order=2)  # central differences: the tangent at each vertex
        self._heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
        # The same tables as Python floats, for one time at a time (`_interp1`): the world asks
        # for the pose at every physics step, where numpy's per-call overhead was most of the cost.
        self._s_list, self._x_list, self._y_list = self._s.tolist(), self._x.tolist(), self._y.tolist()
        self._heading_list = self._heading.tolist()
        # Translating platforms keep the baseline's heading; the carousel turns with the path.
        self._fixed_heading = None if params.kind == "circular" else float(
            th + np.pi / 2 * params.direction
        )

    @cached_property
    def points(self) -> np.ndarray:
        """(n, 3) dense points of the path at conveyor height, start to end."""
        return np.column_stack([self._xy, np.full(len(self._xy), self.height)])

    def _arc(self, t):
        return np.clip(np.asarray(t, dtype=float), 0.0, self.duration) * self.params.speed

    def _arc1(self, t: float) -> float:
        """:meth:`_arc` of one time, in Python floats (the same clip and product)."""
        return min(max(float(t), 0.0), self.duration) * self.params.speed

    def position(self, t) -> np.ndarray:
        """(3,) or (n, 3) positions at time(s) t."""
        if isinstance(t, (float, int)):  # one time (a Python or numpy float): np.interp's arithmetic, without numpy
            s = self._arc1(t)
            j = _segment_of(self._s_list, s)
            return np.array([_interp1(s, j, self._s_list, self._x_list), _interp1(s, j, self._s_list, self._y_list),
                             self.height])
        s = self._arc(t)
        x = np.interp(s, self._s, self._x)
        y = np.interp(s, self._s, self._y)
        return np.stack([x, y, np.full_like(x, self.height)], axis=-1)

    def heading(self, t) -> np.ndarray:
        """Yaw (rad) of the conveyor platform at time(s) t (a float for one time given as a float)."""
        if isinstance(t, (float, int)):
            if self._fixed_heading is not None:
                return self._fixed_heading
            s = self._arc1(t)
            return _interp1(s, _segment_of(self._s_list, s), self._s_list, self._heading_list)
        if self._fixed_heading is not None:
            return np.full(np.shape(t), self._fixed_heading)
        return np.interp(self._arc(t), self._s, self._heading)

    def velocity(self, t) -> np.ndarray:
        """Linear velocity at time(s) t: speed times the path's unit tangent; zero once stopped."""
        t = np.asarray(t, dtype=float)
        s = self._arc(t)
        idx = np.clip(np.searchsorted(self._s, s, side="right") - 1, 0, len(self._s) - 2)
        d = self._xy[idx + 1] - self._xy[idx]
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        moving = ((t >= 0) & (t < self.duration))[..., None]
        v = np.where(moving, d * self.params.speed, 0.0)
        return np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], axis=-1)

    def pose(self, t: float) -> tuple[np.ndarray, tuple[float, float, float, float]]:
        """Position and (x, y, z, w) orientation of the platform at time t."""
        return self.position(t), yaw_quat(float(self.heading(t)))

    def finished(self, t: float) -> bool:
        return t >= self.duration
