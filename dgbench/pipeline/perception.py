"""Simulated perception: noisy target and obstacle estimates at 16 Hz, and the 12 s history.

The paper adds N(0, 10 mm) noise to the estimated object poses, and the same noise to the
obstacles' poses and bounding-box sizes. Here the target's position gets that noise on every
16 Hz frame; obstacles are re-estimated once per iteration (the planner and the agent see one
noisy snapshot each time). Orientation is reported without noise: the paper does not give an
angular noise level, and a pose predictor that is told noisy yaw would not change the study.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..scenario.obstacle import Obstacle

RATE_HZ = 16.0
PERIOD = 1.0 / RATE_HZ
HISTORY_SECONDS = 12.0
HISTORY_LEN = int(round(HISTORY_SECONDS * RATE_HZ))  # 192 frames
POSITION_NOISE = 0.010  # m, standard deviation
SIZE_NOISE = 0.010  # m, on obstacle bounding-box sizes


@dataclass(frozen=True)
class PoseHistory:
    """Estimated target poses, oldest first, at most the last 12 s (192 frames at 16 Hz)."""

    times: np.ndarray  # (n,)
    poses: np.ndarray  # (n, 7) position + quaternion (x, y, z, w)
    #: derived values computed once per history (e.g. the constant-velocity fit), by name
    memo: dict = field(default_factory=dict, compare=False, repr=False)

    def __len__(self) -> int:
        return len(self.times)

    @property
    def latest(self) -> np.ndarray:
        return self.poses[-1]


class Perception:
    """Keeps the history buffer; the episode loop calls `observe` at every 16 Hz tick."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self._times: list[float] = []
        self._poses: list[np.ndarray] = []
        self._history: PoseHistory | None = None

    def observe(self, t: float, true_position, true_quaternion) -> None:
        noisy = np.asarray(true_position, float) + self.rng.normal(0.0, POSITION_NOISE, 3)
        self._times.append(float(t))
        self._poses.append(np.concatenate([noisy, np.asarray(true_quaternion, float)]))
        if len(self._times) > HISTORY_LEN:
            del self._times[0], self._poses[0]
        self._history = None

    def history(self) -> PoseHistory:
        """The history up to the last frame: one read-only object per frame (the grasp's
        tracking asks for it at every physics step, 15 times a frame)."""
        if self._history is None:
            times, poses = np.array(self._times), np.array(self._poses).reshape(-1, 7)
            times.setflags(write=False)
            poses.setflags(write=False)
            self._history = PoseHistory(times, poses)
        return self._history

    def estimate_obstacles(self, obstacles: tuple[Obstacle, ...]) -> tuple[Obstacle, ...]:
        """One noisy snapshot of the obstacles: positions and sizes perturbed, sizes kept
        positive (a perceived box never vanishes)."""
        out = []
        for o in obstacles:
            pos = np.asarray(o.position) + self.rng.normal(0.0, POSITION_NOISE, 3)
            size = np.maximum(np.asarray(o.size) + self.rng.normal(0.0, SIZE_NOISE, 3), 0.005)
            if o.shape == "cylinder":  # stay a cylinder: one radius
                size[1] = size[0]
            narrow = min(o.narrow_width * size[0] / o.size[0], size[0]) if o.shape == "trapezoid" else 0.0
            out.append(Obstacle(o.shape, tuple(pos), o.orientation, tuple(size), narrow))
        return tuple(out)
