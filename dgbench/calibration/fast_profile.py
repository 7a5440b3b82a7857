"""Measures what the virtual clock's operations really cost on this machine.

The frozen ``fast`` profile was set from these measurements of dgbench's own implementations
once; `dgbench calibrate` repeats them so that anyone can see how far a machine is from the
model (the benchmark's numbers do not change: they are charged from the model, not from this).
The ``paper`` profile is calibrated on the reference implementations instead
(:mod:`.reference`, `dgbench calibrate --reference`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import kinematics
from ..collision.planning_scene import PlanningScene
from ..pipeline.clock import PROFILES
from ..pipeline.learned_predictor import default_predictor
from ..pipeline.perception import Perception
from ..scenario.suites import load_setup


@dataclass(frozen=True)
class Measurement:
    operation: str
    measured: float  # seconds, median per call
    frozen: float  # seconds the virtual clock charges


def _per_call(fn, n: int) -> float:
    """Median of 5 timings of n calls, per call."""
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        runs.append((time.perf_counter() - t0) / n)
    return float(np.median(runs))


def calibrate(setup: str = "blocks_3_6", trials: int = 10, seed: int = 0) -> list[Measurement]:
    fast = PROFILES["fast"]
    rng = np.random.default_rng(seed)
    suite = load_setup(setup)
    qs = rng.uniform(-np.pi, np.pi, (200, 6))
    checks = []
    with PlanningScene() as scene:
        for t in suite.trials[:trials]:
            scene.set_obstacles(t.obstacles)
            it = iter(np.tile(qs, (1000, 1)))
            checks.append(_per_call(lambda: scene.is_valid(next(it)), 200))
    poses = [kinematics.fk(q) for q in qs]
    it_pose = iter(poses * 100)
    ik = _per_call(lambda: kinematics.ik(next(it_pose)), 100)
    perception = Perception(rng)
    for k in range(192):
        perception.observe(k / 16, (0.5 + 0.03 * k / 16, 0.0, 0.01), (0, 0, 0, 1))
    history, predictor = perception.history(), default_predictor()
    predict = _per_call(lambda: predictor.predict(history, 12.0, np.linspace(0, 8, 17)), 200)
    return [
        Measurement(f"collision check ({setup}, median of {trials} scenes)", float(np.median(checks)), fast.collision_check),
        Measurement("IK solve (all 8 branches)", ik, fast.ik_solve),
        Measurement("predictor call (the learned predictor, 17 look-aheads)", predict, fast.predictor_call),
        Measurement("agent decision (random: stacked observation + act)", _agent_decision(rng), fast.agent_decision),
    ]


def _agent_decision(rng) -> float:
    """A random decision from a full 5-iteration observation (flattened, as a learned agent
    would read it): what the built-in random agent does, written here because dgbench never
    imports the built-in agents."""
    from ..api import LOOK_AHEAD_RANGE, TIME_BUDGET_RANGE, IterationState, MetaParams, Observation

    states = [IterationState.from_array(rng.normal(size=113).astype(np.float32)) for _ in range(5)]
    draw = np.random.default_rng(0)

    def decide():
        obs = Observation.from_history(states)
        obs.flat()
        MetaParams(float(draw.uniform(*LOOK_AHEAD_RANGE)), float(draw.uniform(*TIME_BUDGET_RANGE)))

    return _per_call(decide, 200)
