"""The compiled certificates never contradict PyBullet, and keep every verdict they had.

A speed-up of :mod:`dgbench.collision.sphere_kernel` may certify more configurations (the
trial rows depend only on ``PlanningScene.is_valid``'s answers, which a correct certificate
does not change), so the invariant is not that verdicts are equal but, for every frozen
configuration: a configuration certified FREE is valid and one certified COLLIDING is
invalid by the answer ``is_valid`` gave before the certificate existed (PyBullet's, for the
configurations the old kernel left UNDECIDED), the old kernel's FREE and COLLIDING verdicts
are given again, and ``is_valid`` still gives the old answer.

tests/data/sphere_kernel_verdicts.npz holds, for a few frozen trials' planning scenes (the
obstacles inflated as the episode plans them), configurations and the verdicts the kernel gave
them at commit 47e7f7d: random ones, ones near the obstacles (IK solutions and edges to them),
small perturbations of undecided and colliding ones, and pairs within 1e-6 of where the
verdict changes along an edge (the decision boundaries, where a reordered test could differ).
``python tests/test_sphere_kernel.py`` regenerates that file from the kernel checked out: run it
only from a checkout of 47e7f7d (the verdicts are the reference the answers file is aligned
with, index by index).

tests/data/sphere_kernel_answers.npz holds ``is_valid``'s answers at commit b30568a (the
kernel of 47e7f7d's verdicts, before the GJK certificates) for those configurations, and
more configurations with their verdicts and answers there: perturbations (1e-4 to 3e-3 rad)
of configurations that kernel left UNDECIDED, and pairs within 1e-6 rad of where the answer
changes along short edges between them (a contact begins: the new certificates' margins).
It was made by ``PYTHONPATH=<a checkout of b30568a> python tests/test_sphere_kernel.py
answers``: regenerate it only from a revision whose answers are the reference.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from dgbench.calibration.near_contact import HOME, bisect_change, near_obstacles
from dgbench.collision.planning_scene import PlanningScene
from dgbench.collision.sphere_kernel import COLLIDING, FREE, UNDECIDED
from dgbench.kinematics import JOINT_UPPER
from dgbench.pipeline.episode import PLANNING_MARGIN, inflated
from dgbench.scenario.suites import load_setup

FIXTURE = Path(__file__).parent / "data" / "sphere_kernel_verdicts.npz"
ANSWERS = Path(__file__).parent / "data" / "sphere_kernel_answers.npz"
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
    out = {}
    for path in (FIXTURE, ANSWERS):
        with np.load(path) as data:
            out.update({name: data[name] for name in data.files})
    return out


@pytest.mark.parametrize("case", CASES, ids=_key)
def test_certificates_agree_with_the_old_answers(frozen, case):
    key = _key(case)
    qs = np.concatenate([frozen[key + "_q"], frozen[key + "_extra_q"]]).astype(np.float64)
    old = np.concatenate([frozen[key + "_verdict"], frozen[key + "_extra_verdict"]]).astype(np.int64)
    answer = np.concatenate([frozen[key + "_answer"], frozen[key + "_extra_answer"]])
    assert len(qs) == len(old) == len(answer) and {FREE, COLLIDING, UNDECIDED} <= set(old.tolist())
    assert (answer[old == FREE]).all() and not (answer[old == COLLIDING]).any()  # the fixtures agree
    with PlanningScene() as scene:
        _set_scene(scene, case)
        bp = scene.broad_phase
        got = np.array([bp.classify(q) for q in qs])
        decided = old != UNDECIDED
        assert np.flatnonzero(decided & (got != old)).tolist() == []  # old certificates kept
        assert np.flatnonzero((got == FREE) & ~answer).tolist() == []  # FREE => valid
        assert np.flatnonzero((got == COLLIDING) & answer).tolist() == []  # COLLIDING => invalid
        assert np.flatnonzero(np.array([scene.is_valid(q) for q in qs]) != answer).tolist() == []
        # run_residual: the first row of a chunk not certified free, and its verdict
        for start in range(0, len(qs), 37):
            stop = min(len(qs), start + 37)
            rows = [i for i in range(start, stop) if got[i] != FREE or (np.abs(qs[i]) > JOINT_UPPER).any()]
            want = (rows[0], got[rows[0]]) if rows else (stop, FREE)
            j, verdict = bp.run_residual(qs, start, stop, JOINT_UPPER)
            assert (j, FREE if verdict is True else COLLIDING if verdict is False else UNDECIDED) == want


def _generate(scene: PlanningScene, rng, n: int) -> np.ndarray:
    """About 4 n configurations of the scene, as float32 within the joint limits."""
    bp = scene.broad_phase
    verdict = lambda q: bp.classify(np.asarray(q, dtype=float))  # noqa: E731
    random = np.concatenate([rng.uniform(-math.pi, math.pi, (n // 2, 6)),
                             np.clip(HOME + rng.normal(0.0, 0.6, (n - n // 2, 6)), -math.pi, math.pi)])
    near = near_obstacles(scene, scene.obstacles, rng, n)
    pool = np.concatenate([random, near])
    seeds = pool[np.array([verdict(q) for q in pool]) != FREE]
    perturbed = seeds[rng.integers(len(seeds), size=n)] + rng.normal(0.0, 1.0, (n, 6)) * rng.choice([1e-3, 1e-2, 0.05], (n, 1))
    boundary: list[np.ndarray] = []
    while len(boundary) < n:
        a, b = pool[rng.integers(len(pool))], pool[rng.integers(len(pool))]
        ts = np.linspace(0.0, 1.0, 16)
        answers = [verdict(a + t * (b - a)) for t in ts]
        for i in np.flatnonzero(np.diff(answers)):
            lo, hi = bisect_change(verdict, a, b, ts[i], ts[i + 1], answers[i], 20)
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


def _answers_extra(scene: PlanningScene, qs: np.ndarray, rng, n: int) -> np.ndarray:
    """n configurations near those of qs the kernel leaves UNDECIDED: 0.6 n perturbations, and
    0.4 n on either side of where ``is_valid``'s answer changes along short edges."""
    bp = scene.broad_phase
    seeds = qs[np.array([bp.classify(q) for q in qs]) == UNDECIDED]
    m = int(0.6 * n)
    perturbed = seeds[rng.integers(len(seeds), size=m)] + rng.normal(0.0, 1.0, (m, 6)) * rng.choice([1e-4, 3e-4, 1e-3, 3e-3], (m, 1))
    boundary: list[np.ndarray] = []
    while len(boundary) < n - m:
        a = seeds[rng.integers(len(seeds))]
        b = a + rng.normal(0.0, 0.02, 6)
        if scene.is_valid(a) == scene.is_valid(b):
            continue
        lo, hi = bisect_change(scene.is_valid, a, b, 0.0, 1.0, scene.is_valid(a), 22)
        boundary += [a + lo * (b - a), a + hi * (b - a)]
    return np.clip(np.concatenate([perturbed, np.array(boundary[: n - m])]), -3.1415, 3.1415).astype(np.float32)


def answers_main() -> None:
    """Write ANSWERS from the dgbench imported (see the module docstring)."""
    out = {}
    with np.load(FIXTURE) as data, PlanningScene() as scene:
        for i, case in enumerate(CASES):
            _set_scene(scene, case)
            key = _key(case)
            qs = data[key + "_q"].astype(np.float64)
            extra = _answers_extra(scene, qs, np.random.default_rng(200 + i), 1000)
            out[key + "_answer"] = np.array([scene.is_valid(q) for q in qs])
            out[key + "_extra_q"] = extra
            out[key + "_extra_verdict"] = np.array([scene.broad_phase.classify(q) for q in extra.astype(np.float64)], dtype=np.int8)
            out[key + "_extra_answer"] = np.array([scene.is_valid(q) for q in extra.astype(np.float64)])
    np.savez_compressed(ANSWERS, **out)
    print(ANSWERS, ANSWERS.stat().st_size, "bytes", {k: v.shape for k, v in out.items()})


if __name__ == "__main__":
    answers_main() if sys.argv[1:] == ["answers"] else main()
