"""A Kalman filter with a constant-velocity model: the classical baseline for the learned predictor.

Each planar axis is a (position, velocity) state driven by white acceleration noise of spectral
density `ACCEL_DENSITY`, observed with the perception's 10 mm noise. The filter runs over the
whole history (up to 12 s) at every call and extrapolates the filtered state linearly. Both
axes share their times and noise levels, hence one covariance for both, in scalar arithmetic.
Height is the mean of the last two seconds of estimates and the orientation the latest one,
as in `ConstantVelocity`.

`ACCEL_DENSITY` was chosen on the training seed space (`dgbench.learning.predictor_eval.
tune_kalman`): the value with the smallest position error averaged over the four trajectory
types and look-aheads 0-8 s. Smaller values trust the line longer (better on linear paths),
larger ones follow turns sooner (better on curved ones).
"""

from __future__ import annotations

import numpy as np

from .perception import PERIOD, POSITION_NOISE, PoseHistory
from .predictor import FIT_WINDOW

ACCEL_DENSITY = 1e-4  # (m/s^2)^2 / Hz
INITIAL_SPEED_SD = 0.1  # m/s: prior on the velocity (the fastest conveyor moves at 10 cm/s)
Z_FRAMES = int(round(FIT_WINDOW / PERIOD))


def filter_track(times: np.ndarray, xy: np.ndarray, q: float = ACCEL_DENSITY) -> tuple[np.ndarray, np.ndarray]:
    """Filtered (position (2,), velocity (2,)) at the last of the frames (n,), (n, 2)."""
    r = POSITION_NOISE**2
    p = xy[0].astype(float).copy()
    v = np.zeros(2)
    P00, P01, P11 = r, 0.0, INITIAL_SPEED_SD**2
    for k in range(1, len(times)):
        dt = float(times[k] - times[k - 1])
        # predict: x <- F x, P <- F P F' + Q
        p = p + dt * v
        P00, P01, P11 = (P00 + 2 * dt * P01 + dt * dt * P11 + q * dt**3 / 3,
                         P01 + dt * P11 + q * dt * dt / 2,
                         P11 + q * dt)
        # update with the measured position
        s = P00 + r
        k0, k1 = P00 / s, P01 / s
        innovation = xy[k] - p
        p = p + k0 * innovation
        v = v + k1 * innovation
        P00, P01, P11 = (1 - k0) * P00, (1 - k0) * P01, P11 - k1 * P01
    return p, v


class KalmanPredictor:
    """Constant-velocity Kalman filter over the history, extrapolated to each look-ahead."""

    name = "kalman"

    def __init__(self, accel_density: float = ACCEL_DENSITY):
        self.q = accel_density

    def predict(self, history: PoseHistory, now: float, look_ahead) -> np.ndarray:
        la = np.atleast_1d(np.asarray(look_ahead, dtype=float))
        if len(history) == 0:
            raise ValueError("cannot predict from an empty history")
        p, v = filter_track(history.times, history.poses[:, :2], self.q)
        dt = (now - history.times[-1]) + la
        xy = p[None, :] + dt[:, None] * v[None, :]
        z = np.full(len(la), history.poses[-Z_FRAMES:, 2].mean())
        quat = np.repeat(history.latest[None, 3:7], len(la), axis=0)
        return np.column_stack([xy, z, quat])
