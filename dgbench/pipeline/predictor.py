"""Object pose predictors: from the perception history, the target's pose some seconds ahead.

Every predictor answers for a batch of look-ahead times at once, since the whole predicted
trajectory over the predictable range is one query (the learned predictor's batched forward
pass, and the agents' `predict_many` tool).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .perception import PoseHistory

FIT_WINDOW = 2.0  # s of history the constant-velocity fit uses (32 frames: slope noise ~3 mm/s)
MIN_FRAMES = 8  # fewer frames give a slope too noisy to extrapolate (~2.5 cm/s at 8)
MAX_LOOK_AHEAD = 8.0


class Predictor(Protocol):
    name: str

    def predict(self, history: PoseHistory, now: float, look_ahead) -> np.ndarray:
        """Poses (n, 7) at times now + look_ahead (n,), from the history up to now."""
        ...


def fit_velocity(history: PoseHistory) -> tuple[np.ndarray, np.ndarray]:
    """(position at the latest frame, velocity) of a least-squares line through the last
    `FIT_WINDOW` seconds of estimated positions; with fewer than `MIN_FRAMES` frames, their
    mean and zero velocity. Computed once per history (copies are returned)."""
    fit = history.memo.get("fit_velocity")
    if fit is None:
        fit = history.memo["fit_velocity"] = _fit_velocity(history)
    return fit[0].copy(), fit[1].copy()


def _fit_velocity(history: PoseHistory) -> tuple[np.ndarray, np.ndarray]:
    t = history.times
    recent = t >= t[-1] - FIT_WINDOW - 1e-9
    ts, ps = t[recent], history.poses[recent, :3]
    if len(ts) < MIN_FRAMES:
        return ps.mean(axis=0), np.zeros(3)
    tc = ts - ts.mean()
    velocity = (tc[:, None] * (ps - ps.mean(axis=0))).sum(axis=0) / (tc * tc).sum()
    velocity[2] = 0.0  # the conveyor moves in the plane
    return ps.mean(axis=0) + velocity * (t[-1] - ts.mean()), velocity


class ConstantVelocity:
    """Least-squares line through the last two seconds of estimated positions, extrapolated.

    The fit averages out the perception noise (10 mm per frame) that a two-point difference
    would amplify; orientation is held at the latest estimate.
    """

    name = "constant_velocity"

    def predict(self, history: PoseHistory, now: float, look_ahead) -> np.ndarray:
        la = np.atleast_1d(np.asarray(look_ahead, dtype=float))
        if len(history) == 0:
            raise ValueError("cannot predict from an empty history")
        anchor, velocity = fit_velocity(history)
        dt = (now - history.times[-1]) + la
        pos = anchor[None, :] + dt[:, None] * velocity[None, :]
        quat = np.repeat(history.latest[None, 3:], len(la), axis=0)
        return np.concatenate([pos, quat], axis=1)
