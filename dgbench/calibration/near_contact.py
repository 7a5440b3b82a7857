"""Configurations near contact, drawn the way the broad-phase tests and the residual benchmark
draw them: IK solutions beside the obstacles' faces and the edges to them, and points within
millimetres of where an edge's answer changes (contacts with obstacles, the arm, the ground).

Shared by ``tests/test_broad_phase.py`` and ``benchmarks/residual_cost.py``, so that neither
imports the other; nothing of a run imports it.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from .. import kinematics as K
from ..collision.planning_scene import PlanningScene
from ..pipeline import motion_planner as mp

HOME = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])


def near_obstacles(scene: PlanningScene, obstacles, rng, n: int) -> np.ndarray:
    """IK solutions (with joint noise) of tcp poses up to 10 cm off the obstacles' boxes,
    and the configurations on edges from the start pose to them."""
    out = []
    while len(out) < n:
        o = obstacles[rng.integers(len(obstacles))]
        R = np.array(p.getMatrixFromQuaternion(o.orientation)).reshape(3, 3)
        local = rng.uniform(-0.5, 0.5, 3) * np.asarray(o.size)
        axis = rng.integers(3)
        local[axis] = math.copysign(o.size[axis] / 2 + rng.uniform(0.0, 0.1), rng.normal())
        T = np.eye(4)
        T[:3, :3] = _random_rotation(rng)
        T[:3, 3] = np.asarray(o.position) + R @ local
        for q in K.ik(T):
            out.append(K.wrap(q + rng.normal(0.0, 0.03, 6)))
            out.extend(mp.edge_configurations(HOME, q, 0.2)[::2])
    return np.clip(np.array(out[:n]), -math.pi, math.pi)


def _random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return np.array(p.getMatrixFromQuaternion((q / np.linalg.norm(q)).tolist())).reshape(3, 3)


def bisect_change(answer, a: np.ndarray, b: np.ndarray, lo: float, hi: float, at_lo, iterations: int) -> tuple[float, float]:
    """[lo, hi] halved ``iterations`` times around where ``answer(a + t (b - a))`` stops being
    ``at_lo`` (its answer at ``lo``)."""
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if answer(a + mid * (b - a)) == at_lo:
            lo = mid
        else:
            hi = mid
    return lo, hi


def near_contacts(scene: PlanningScene, qs: np.ndarray, rng, n_edges: int) -> np.ndarray:
    """Configurations within 1e-4 rad of where the old path's answer changes along edges
    between random pairs of qs (contacts with obstacles, the arm itself, the ground), and
    0.002 to 0.05 rad from there along the edge (millimetres to centimetres from contact,
    where the broad phase's margins decide)."""
    bodies = scene.obstacle_ids
    valid = lambda q: not scene.robot.in_collision(q, bodies)  # noqa: E731
    out = []
    for _ in range(n_edges):
        a, b = qs[rng.integers(len(qs))], qs[rng.integers(len(qs))]
        ts = np.linspace(0.0, 1.0, 12)
        answers = [valid(a + t * (b - a)) for t in ts]
        for i in np.flatnonzero(np.diff(answers)):
            lo, hi = bisect_change(valid, a, b, ts[i], ts[i + 1], answers[i], 14)
            out += [a + lo * (b - a), a + hi * (b - a)]
            step = (b - a) / max(np.abs(b - a).max(), 1e-9)  # 1 rad on the joint that moves most
            out += [np.clip(a + lo * (b - a) + d * step, -math.pi, math.pi) for d in (-0.05, -0.02, -0.01, -0.005, -0.002, 0.002, 0.005, 0.01, 0.02, 0.05)]
    return np.array(out).reshape(-1, 6)
