"""Data for the learned pose predictor: histories and future poses of analytic conveyor paths.

Pure numpy and fast: a trajectory is drawn from the Appendix ranges exactly as a trial draws
it (`trajectory.sample_params`, object yaw uniform on the platform), and positions come from
`Trajectory` itself, with no simulator. Each trajectory gives several histories, each ending
at a frame drawn uniformly over the trajectory (so about a third of them are shorter than
12 s, as at the start of an episode), and each history several horizons drawn uniformly in
[0, MAX_HORIZON] s, kept inside the trajectory (the episode ends when the conveyor stops, so
poses after the end are never asked for).

Trajectory i of a kind draws from `train_seed("predictor/<split>/<kind>", i)`: the training
seed space, with "train" and "val" splits disjoint from each other; the evaluation set
(`predictor_eval`) draws from the "eval" space, so training never sees an evaluation path.

The stored positions are clean; the perception noise (N(0, 10 mm) per frame and axis) is drawn
when a batch is made, from a generator the caller seeds, so every epoch sees fresh noise and
a run is reproduced from its seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..pipeline.learned_predictor import HISTORY_LEN, MAX_HORIZON, encode_targets, history_features
from ..pipeline.perception import POSITION_NOISE, RATE_HZ
from ..scenario.setups import CONVEYOR_TOP
from ..scenario.trajectory import KINDS, Trajectory, TrajectoryParams, sample_params
from ..seeding import rng_for, train_seed

SPLITS = ("train", "val")


@dataclass(frozen=True)
class DataSpec:
    """How much data one split holds."""

    trajectories_per_kind: int = 5000
    histories_per_trajectory: int = 12
    horizons_per_history: int = 8
    split: str = "train"

    @property
    def n_histories(self) -> int:
        return len(KINDS) * self.trajectories_per_kind * self.histories_per_trajectory


@dataclass(frozen=True)
class PredictorData:
    """S histories with K horizons each. Positions are planar and relative to the history's
    clean latest position (translation does not matter and float32 keeps sub-micron detail);
    histories are right-aligned in HISTORY_LEN slots, older empty slots repeat the first frame."""

    kind: np.ndarray  # (S,) int8, index into KINDS
    xy: np.ndarray  # (S, L, 2) float32, m
    yaw: np.ndarray  # (S, L) float32, rad, unwrapped along the history
    lengths: np.ndarray  # (S,) int16, valid frames
    horizon: np.ndarray  # (S, K) float32, s after the latest frame
    target_xy: np.ndarray  # (S, K, 2) float32, m, same origin as xy
    target_yaw: np.ndarray  # (S, K) float32, rad

    def __len__(self) -> int:
        return len(self.kind)


@dataclass(frozen=True)
class Batch:
    """Network inputs and targets for a set of histories, with noise applied."""

    x: np.ndarray  # (B, N_INPUTS) float32
    horizon: np.ndarray  # (B, K) float32
    y: np.ndarray  # (B, K, 3) float32, network units
    kind: np.ndarray  # (B,) int8, index into KINDS


def trajectory_seed(split: str, kind: str, index: int) -> int:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
    return train_seed(f"predictor/{split}/{kind}", index)


def draw_trajectory(seed: int, kind: str) -> tuple[Trajectory, float]:
    """A conveyor path from the Appendix ranges and the target's yaw on its platform."""
    rng = rng_for(seed, "trajectory")
    params: TrajectoryParams = sample_params(kind, rng)
    object_yaw = float(rng.uniform(-np.pi, np.pi))
    return Trajectory(params, CONVEYOR_TOP), object_yaw


def frame_times(last_frame: np.ndarray) -> np.ndarray:
    """(H, L) times of the right-aligned frames ending at frame indices (H,); negative = absent."""
    j = np.arange(HISTORY_LEN) - (HISTORY_LEN - 1)
    return (last_frame[:, None] + j[None, :]) / RATE_HZ


def sample_histories(traj: Trajectory, object_yaw: float, rng: np.random.Generator, n: int, k: int) -> PredictorData:
    """n histories of one trajectory with k horizons each (see the module docstring)."""
    last_frame = rng.integers(0, int(np.floor(traj.duration * RATE_HZ)) + 1, size=n)
    times = frame_times(last_frame)
    lengths = np.minimum(last_frame + 1, HISTORY_LEN)
    t_last = last_frame / RATE_HZ
    reach = np.minimum(MAX_HORIZON, traj.duration - t_last)
    horizon = rng.uniform(0.0, 1.0, size=(n, k)) * reach[:, None]
    pos = traj.position(np.maximum(times, 0.0))[..., :2]  # absent slots repeat the first frame
    yaw = traj.heading(np.maximum(times, 0.0)) + object_yaw
    t_target = t_last[:, None] + horizon
    target = traj.position(t_target)[..., :2]
    target_yaw = traj.heading(t_target) + object_yaw
    origin = pos[:, -1:, :]
    return PredictorData(
        kind=np.full(n, KINDS.index(traj.params.kind), dtype=np.int8),
        xy=(pos - origin).astype(np.float32),
        yaw=yaw.astype(np.float32),
        lengths=lengths.astype(np.int16),
        horizon=horizon.astype(np.float32),
        target_xy=(target - origin).astype(np.float32),
        target_yaw=target_yaw.astype(np.float32),
    )


def concat(parts: list[PredictorData]) -> PredictorData:
    return PredictorData(*(np.concatenate([getattr(p, f) for p in parts]) for f in PredictorData.__dataclass_fields__))


def generate(spec: DataSpec, progress=None) -> PredictorData:
    """The split's data, the same for the same spec on any machine. `progress(n)` is called
    with the number of trajectories done since the last call."""
    parts = []
    for kind in KINDS:
        for i in range(spec.trajectories_per_kind):
            seed = trajectory_seed(spec.split, kind, i)
            traj, object_yaw = draw_trajectory(seed, kind)
            parts.append(sample_histories(traj, object_yaw, rng_for(seed, "histories"),
                                          spec.histories_per_trajectory, spec.horizons_per_history))
            if progress is not None and (i + 1) % 100 == 0:
                progress(100)
        if progress is not None and spec.trajectories_per_kind % 100:
            progress(spec.trajectories_per_kind % 100)
    return concat(parts)


def make_batch(data: PredictorData, index: np.ndarray, rng: np.random.Generator) -> Batch:
    """Inputs and targets of histories `index`, with fresh perception noise from rng."""
    xy = data.xy[index].astype(np.float64)
    xy += rng.normal(0.0, POSITION_NOISE, xy.shape)
    x, phi = history_features(xy, data.yaw[index], data.lengths[index])
    y = encode_targets(phi, xy[:, -1], data.yaw[index, -1], data.target_xy[index], data.target_yaw[index])
    return Batch(x, data.horizon[index], y, data.kind[index])

