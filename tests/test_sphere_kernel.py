"""The compiled certificates' verdicts are frozen: a speed-up of :mod:`dgbench.pipeline.sphere_kernel`
must give every configuration the verdict it had before (the trial rows depend on them).

tests/data/sphere_kernel_verdicts.npz holds, for a few frozen trials' planning scenes (the
obstacles inflated as the episode plans them), configurations and the verdicts the kernel gave
them at commit 47e7f7d: random ones, ones near the obstacles (IK solutions and edges to them),
small perturbations of undecided and colliding ones, and pairs within 1e-6 of where the
verdict changes along an edge (the decision boundaries, where a reordered test could differ).
``python tests/test_sphere_kernel.py`` regenerates the file from the kernel checked out: do it
only at a revision whose verdicts are meant to become the reference.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dgbench.kinematics import JOINT_UPPER
from dgbench.pipeline.episode import PLANNING_MARGIN, inflated
from dgbench.pipeline.planning_scene import PlanningScene
from dgbench.pipeline.sphere_kernel import COLLIDING, FREE
from dgbench.suites import load_setup

FIXTURE = Path(__file__).parent / "data" / "sphere_kernel_verdicts.npz"
#: (setup, trial index, gripper angle): the scenes whose verdicts are frozen.
CASES = (
    ("blocks_3_6", 0, 0.0),
    ("blocks_3_6", 1, 0.0),
    ("blocks_7_9", 0, 0.6),
    ("household", 0, 0.0),
    ("cluttered_household", 0, 0.0),
)


def _key(case) -> str:
    setup, k, angle = case
    return f"{setup}_{k}_{angle}"


def _set_scene(scene: PlanningScene, case) -> None:
    setup, k, angle = case
    scene.set_gripper_angle(angle)
    scene.set_obstacles(inflated(load_setup(setup).trials[k].obstacles, PLANNING_MARGIN))


@pytest.fixture(scope="module")
def frozen():
    with np.load(FIXTURE) as data:
        return {name: data[name] for name in data.files}


@pytest.mark.parametrize("case", CASES, ids=_key)
def test_verdicts_are_the_frozen_ones(frozen, case):
    qs = frozen[_key(case) + "_q"].astype(np.float64)
    expected = frozen[_key(case) + "_verdict"].astype(np.int64)
    assert len(qs) >= 1000 and {FREE, COLLIDING, 0} <= set(expected.tolist())
    with PlanningScene() as scene:
        _set_scene(scene, case)
        bp = scene.broad_phase
        got = np.array([bp.classify(q) for q in qs])
        assert np.flatnonzero(got != expected).tolist() == []
        # classify_run: the first row of a chunk not certified free, and its verdict
        for start in range(0, len(qs), 37):
            stop = min(len(qs), start + 37)
            rows = [i for i in range(start, stop) if expected[i] != FREE or (np.abs(qs[i]) > JOINT_UPPER).any()]
            want = (rows[0], expected[rows[0]]) if rows else (stop, FREE)
            assert tuple(bp.classify_run(qs, start, stop, JOINT_UPPER)) == want


def _generate(scene: PlanningScene, rng, n: int) -> np.ndarray:
    """About 4 n configurations of the scene, as float32 within the joint limits."""
    from test_broad_phase import _near_obstacles

    bp = scene.broad_phase
    verdict = lambda q: bp.classify(np.asarray(q, dtype=float))  # noqa: E731
    home = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
    random = np.concatenate([rng.uniform(-math.pi, math.pi, (n // 2, 6)),
                             np.clip(home + rng.normal(0.0, 0.6, (n - n // 2, 6)), -math.pi, math.pi)])
    near = _near_obstacles(scene, scene.obstacles, rng, n)
    pool = np.concatenate([random, near])
    seeds = pool[np.array([verdict(q) for q in pool]) != FREE]
    perturbed = seeds[rng.integers(len(seeds), size=n)] + rng.normal(0.0, 1.0, (n, 6)) * rng.choice([1e-3, 1e-2, 0.05], (n, 1))
    boundary: list[np.ndarray] = []
    while len(boundary) < n:
        a, b = pool[rng.integers(len(pool))], pool[rng.integers(len(pool))]
        ts = np.linspace(0.0, 1.0, 16)
        answers = [verdict(a + t * (b - a)) for t in ts]
        for i in np.flatnonzero(np.diff(answers)):
            lo, hi = ts[i], ts[i + 1]
            for _ in range(20):
                mid = 0.5 * (lo + hi)
                if verdict(a + mid * (b - a)) == answers[i]:
                    lo = mid
                else:
                    hi = mid
            step = (b - a) / max(np.abs(b - a).max(), 1e-9)
            boundary += [a + lo * (b - a), a + hi * (b - a)]
            boundary += [a + lo * (b - a) + d * step for d in (-0.003, -0.001, 0.001, 0.003)]
    qs = np.concatenate([random, near, perturbed, np.array(boundary[:n])])
    return np.clip(qs, -3.1415, 3.1415).astype(np.float32)


def main() -> None:
    out = {}
    with PlanningScene() as scene:
        for i, case in enumerate(CASES):
            _set_scene(scene, case)
            qs = _generate(scene, np.random.default_rng(100 + i), 300)
            out[_key(case) + "_q"] = qs
            out[_key(case) + "_verdict"] = np.array([scene.broad_phase.classify(q) for q in qs.astype(np.float64)], dtype=np.int8)
    np.savez_compressed(FIXTURE, **out)
    print(FIXTURE, FIXTURE.stat().st_size, "bytes", {k: v.shape for k, v in out.items()})


if __name__ == "__main__":
    main()
