"""The broad phase's numpy test: the reference the compiled certificates are held to.

Production asks only the compiled kernel (`sphere_kernel.classify`, and its record of what is
left for PyBullet: `BroadPhase.residual`). This is the earlier numpy path, the same spheres,
planes and ground test without the kernel's support planes, vertices and GJK: every
configuration the kernel leaves undecided it leaves undecided too, with at least the kernel's
residual (test_broad_phase holds the two to that), and the tests read its intermediate
geometry (frames, sphere centres, lowest heights). Here, not in tests/, because
``benchmarks/residual_cost.py`` measures the kernel against it too; nothing of a run imports it.
"""

from __future__ import annotations

import math

import numpy as np

from ..collision import broad_phase as bp
from ..kinematics import HALF_PI, chain


def _reduce_or(near: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Per group of consecutive entries (last axis, groups beginning at ``starts``): any."""
    return np.logical_or.reduceat(near, starts, axis=-1) if near.shape[-1] else near


class NumpyBroadPhase:
    """The numpy test of a :class:`~dgbench.collision.broad_phase.BroadPhase` (its obstacles
    as last set): ``check(q)`` answers True, False or the :class:`Residual` for PyBullet."""

    def __init__(self, b: bp.BroadPhase) -> None:
        self.b = b
        n = len(b.radius)
        # Homogeneous centres in S (4, S): picked from (frame stack (25, 4) @ centres (4, S)).
        self._centre_h = np.concatenate([b.centre, np.ones((n, 1))], axis=1).T.copy()
        rows = np.concatenate([3 * b.frame[None, :] + np.arange(3)[:, None], np.full((1, n), 24)])
        self._pick = rows * n + np.arange(n)  # (4, S) flat indices
        self._ground_frames = {}  # frame -> (ground link indices, stacked vertices (3, n), starts)
        for f in sorted(set(b.link_frame[b.ground_links].tolist())):
            gs = np.flatnonzero(b.link_frame[b.ground_links] == f)
            verts = [b.shapes[b.ground_links[g]].carried_vertices() for g in gs]
            self._ground_frames[f] = (gs, np.concatenate(verts).T.copy(), np.cumsum([0] + [len(v) for v in verts[:-1]]))
        self._base_planes = [fb for fa, fb in b._plane_pairs if fa == 0]

    def __getattr__(self, name):  # the broad phase's own arrays
        return getattr(self.b, name)

    def _frames(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Frame stack (25, 4) in S (rows 3f..3f+2: frame f; last: (0, 0, 0, 1)) and the
        homogeneous sphere centres (4, S) in S, for one configuration (6 floats)."""
        F = np.empty((25, 4))
        chain(np.asarray(q, dtype=np.float64), F)
        return F, (F @ self._centre_h).take(self._pick)

    @staticmethod
    def _to_world(q1: float) -> np.ndarray:
        """(4, 4): homogeneous S coordinates -> world coordinates."""
        c, s = math.cos(q1), math.sin(q1)
        return np.array(((c, -s, 0.0, 0.0), (s, c, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0)))

    def _near_obstacles(self, obs_h: np.ndarray, W: np.ndarray) -> np.ndarray:
        """(..., O + 1, So): obstacle-sphere pairs not certified free, the ground last: the
        sphere's distance to the box is not more than its radius. obs_h (..., 3 (O + 1), 4)
        maps S coordinates to the boxes' frames, W (..., 4, S) holds the centres."""
        L = obs_h @ W[..., self._obs]  # (..., 3 (O + 1), So): local coordinates
        np.abs(L, out=L)
        L -= self._obs_half
        np.maximum(L, 0.0, out=L)
        L *= L
        return L.reshape(L.shape[:-2] + (L.shape[-2] // 3, 3, L.shape[-1])).sum(axis=-2) <= self._obs_r2

    def _near_self(self, W: np.ndarray) -> np.ndarray:
        """(..., SP): sphere pairs of self pairs not certified free; W (..., 4, S)."""
        W = W[..., :3, :]
        D = W.take(self._self_a, axis=-1)
        D -= W.take(self._self_b, axis=-1)
        D *= D
        return D.sum(axis=-2) <= self._self_r2

    def _lowest(self, q, F: np.ndarray) -> dict[int, float]:
        """Lower bounds on the height of the lowest vertex of each table frame."""
        a2 = HALF_PI + q[1]
        a3 = a2 + q[2]
        angles = (a2, a3, a3 + HALF_PI + q[3])  # of frames 2, 3, 4
        heights = F[bp._TABLE_ROWS, 3].tolist()
        return {f: heights[f - 2] - table[bp._cell(angles[f - 2])] for f, table in self._tables.items()}

    def _unseparated_planes(self, q, lows: dict[int, float]) -> list[tuple[int, int]]:
        """The frame pairs with a plane that the plane does not separate."""
        out = [(0, f) for f in self._base_planes if lows[f] <= self._above_base]
        if self._wrist_bottoms:
            top = self._forearm_top[bp._cell(HALF_PI + q[3])] + 2 * self.margin
            c6 = bp._cell(q[5])
            for f, (z, table) in self._wrist_bottoms.items():
                if (z if table is None else z - table[c6]) <= top:
                    out.append((bp._FOREARM, f))
        return out

    def _ground_vertices(self, F: np.ndarray, frames) -> tuple[bool, list[int]]:
        """robot.py's ground test of the links carried by ``frames``: (one certainly below,
        the ground links undecided)."""
        unsure: list[int] = []
        for f in frames:
            gs, verts, starts = self._ground_frames[f]
            row = F[3 * f + 2]  # the z row of the carrier frame
            z = np.minimum.reduceat(row[:3] @ verts + row[3], starts)
            if (z < -bp.GROUND_TOLERANCE).any():
                return True, []
            unsure += gs[z <= bp.GROUND_TOLERANCE].tolist()
        return False, unsure

    def _decide(self, q, F, W, near_obstacle, near_self, obstacle_test) -> bool | bp.Residual:
        """The verdict for one configuration from its frames, sphere centres and obstacle
        sphere test (``near_self``: its self sphere test, or None to make it here)."""
        lows = self._lowest(q, F)
        o_any = near_obstacle.any()
        if not o_any and min(lows.values(), default=1.0) > self._above_base:  # ground and base planes clear
            if near_self is None:
                near_self = self._near_self(W)
            if not near_self.any():
                return True  # the usual case along a free edge

        n_obstacles = self._n_obstacles
        exact = {f for f, low in lows.items() if low <= bp.GROUND_TOLERANCE}
        if o_any:
            near_ground = near_obstacle[n_obstacles] & self._ground_mask
            if near_ground.any():
                exact.update(self.link_frame[self._obs_link[near_ground]].tolist())
        ground: list[int] = []
        if exact:
            below, ground = self._ground_vertices(F, sorted(exact))
            if below:
                return False

        pairs: tuple[tuple[int, int], ...] = ()
        if o_any and n_obstacles:
            o, s = np.nonzero(near_obstacle[:n_obstacles])
            pairs = tuple(sorted(set(zip(self._obs_link[s].tolist(), o.tolist()))))
            if pairs and obstacle_test is not None:
                if obstacle_test(pairs):
                    return False
                pairs = ()

        # A self pair is left when neither its plane (if it has one) nor its spheres separate it.
        planes = self._unseparated_planes(q, lows)
        left = [i for pair in planes if pair[0] == 0 for i in self._plane_pairs[pair]]
        if near_self is None:
            near_self = self._near_self(W)
        if near_self.any():
            failed = set(planes)
            for i in self._self_ids[np.flatnonzero(_reduce_or(near_self, self._self_starts))].tolist():
                pair = self._self_frames[i]
                if pair in failed or pair not in self._plane_pairs:
                    left.append(i)
        if not (ground or pairs or left):
            return True
        return bp.Residual(pairs, tuple(sorted(left)), tuple(ground))

    def check(self, q, obstacle_test=None) -> bool | bp.Residual:
        """One configuration (6,): True (certainly free), False (certainly colliding), or
        the tests left for PyBullet.

        ``obstacle_test``: called with the obstacle pairs left, before the self tests are
        made, to test them at once (most contacts are with obstacles, and one makes the
        rest unnecessary); its True means a contact (verdict False), False that they are
        free (they are then not in the Residual).
        """
        q = np.asarray(q, dtype=float).tolist()
        F, W = self._frames(q)
        near_obstacle = self._near_obstacles(self._obs_h @ self._to_world(q[0]), W)
        return self._decide(q, F, W, near_obstacle, None, obstacle_test)


def obstacle_rows_numpy(obstacles) -> tuple[np.ndarray, np.ndarray]:
    """`broad_phase._obstacle_rows` as numpy computed it until it moved to Python floats: the
    reference it must equal to the bit."""
    n = len(obstacles)
    q = np.array([o.orientation for o in obstacles], dtype=float)
    x, y, z, w = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    R = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )  # (n, 3, 3)
    RT = np.swapaxes(R, 1, 2)
    p = np.array([o.position for o in obstacles], dtype=float)
    rows = np.concatenate([RT, -(RT @ p[:, :, None])], axis=2).reshape(3 * n, 4)
    half = (np.array([o.size for o in obstacles], dtype=float) / 2).reshape(3 * n, 1)
    return rows, half
