"""The learned object pose predictor (paper, Sec. "Object Pose Predictor" and its Appendix).

A fully connected encoder turns the last 12 s of estimated poses (16 Hz, 192 frames) into a
128-d feature; the horizon is appended and a fully connected head gives the pose there. The
encoder runs once per call and the head once per look-ahead, so the whole predicted
trajectory over the predictable range is one batched pass. Inference here is plain numpy on
the shipped float32 weights (`dgbench/data/predictor_mlp.npz`): an episode call costs tens of
microseconds and workers never import torch. `dgbench.learning.predictor_train` trains the
same network in torch and exports these weights; a test holds the two forward passes equal.

Representation (the same function builds training inputs and inference inputs):

- Every pose is relative to the previous one: per-frame deltas of planar position and yaw.
  At the fixed 16 Hz rate a frame's velocity is its delta times 16, so the deltas carry the
  paper's "poses and velocities" once.
- Frame: positions are rotated into a frame whose x axis is the direction of the least-squares
  velocity over the whole available history, and predictions are rotated back. Trajectories
  come at every angle theta in [0, 360) degrees; in this frame the network sees one canonical
  direction of travel instead of learning every rotation. (The target's own yaw cannot serve:
  it carries the object's random yaw on the platform.)
- Short histories (the episode starts with one frame): the 191 deltas are right-aligned, the
  missing older ones are zero, and the fraction of the history present is one more input.
- Output: displacement from the latest estimated position, in that frame, and the yaw change
  from the latest estimate. Height is not learned (the conveyor is planar): it is the mean of
  the last two seconds of estimated heights, as in the constant-velocity fit. Roll and pitch
  are kept from the latest estimate; the yaw change is applied about the world z axis.
- Horizon: the network is asked for time ``now + look_ahead - times[-1]`` after the latest
  frame, so time charged since that frame is accounted for (trained over [0, 8.25] s).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .perception import HISTORY_LEN, PERIOD, PoseHistory
from .predictor import FIT_WINDOW, MAX_LOOK_AHEAD

FORMAT = 1  # bump when the representation below changes; shipped weights record it
N_DELTAS = HISTORY_LEN - 1  # 191 relative poses between 192 frames
N_INPUTS = 3 * N_DELTAS + 1  # dx, dy, dyaw per delta, and the history fraction
FEATURE_DIM = 128
POS_UNIT = 0.01  # m: per-frame deltas scaled by the perception noise level
YAW_UNIT = 0.01  # rad: per-frame yaw change (the carousel turns at most 0.0096 rad a frame)
OUT_UNIT = 0.1  # m: predicted displacement scale
HORIZON_UNIT = MAX_LOOK_AHEAD  # s: the appended horizon is h / 8 s
MAX_HORIZON = MAX_LOOK_AHEAD + 4 * PERIOD  # s: horizons seen in training (a charge may follow the frame)
Z_FRAMES = int(round(FIT_WINDOW / PERIOD))  # heights averaged for the predicted height
HEAD_CHUNK = 16  # rows per head product (see MLPWeights.decode)
WEIGHTS_FILE = "predictor_mlp.npz"
METADATA_FILE = "predictor_mlp.json"


class WeightsError(RuntimeError):
    """Missing, corrupt or incompatible predictor weights; the message names the file."""


# ---------------------------------------------------------------- representation


def quat_yaw(q) -> np.ndarray:
    """Yaw (rad) of quaternions (..., 4) in (x, y, z, w) order."""
    q = np.asarray(q, dtype=float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap(a):
    """Angles into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def motion_angle(xy: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """(B,) direction (rad) of the least-squares velocity through the valid frames of
    right-aligned (B, L, 2) positions; 0 for a single frame."""
    B, L, _ = xy.shape
    k = np.arange(L, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.float64)
    kbar = (L - 1) - (lengths - 1) / 2  # mean index of the valid (last `lengths`) frames
    tc = (k[None, :] - kbar[:, None]) * (k[None, :] >= (L - lengths)[:, None])
    slope = np.matmul(tc[:, None, :], xy)[:, 0]  # sum of tc (p - mean p): the tc sum to zero
    return np.arctan2(slope[:, 1], slope[:, 0])


def history_features(xy: np.ndarray, yaw: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Network inputs (B, N_INPUTS) float32 and the frame angle (B,) from right-aligned
    histories: planar positions (B, L, 2), yaws (B, L) and valid frame counts (B,), with
    L = HISTORY_LEN. Values in the invalid (older) slots are ignored."""
    xy = np.asarray(xy, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    lengths = np.asarray(lengths)
    B, L, _ = xy.shape
    if L != HISTORY_LEN:
        raise ValueError(f"histories must hold {HISTORY_LEN} slots, got {L}")
    phi = motion_angle(xy, lengths)
    c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
    d = np.diff(xy, axis=1)  # (B, L-1, 2): rotating the deltas equals differencing rotated positions
    dx = c * d[..., 0] + s * d[..., 1]
    dy = -s * d[..., 0] + c * d[..., 1]
    dyaw = wrap(np.diff(yaw, axis=1))
    valid = np.arange(L - 1)[None, :] >= (L - lengths)[:, None]  # delta j joins slots j, j+1: both present
    out = np.empty((B, N_INPUTS), dtype=np.float32)
    out[:, :N_DELTAS] = dx * valid / POS_UNIT
    out[:, N_DELTAS : 2 * N_DELTAS] = dy * valid / POS_UNIT
    out[:, 2 * N_DELTAS : 3 * N_DELTAS] = dyaw * valid / YAW_UNIT
    out[:, -1] = lengths / HISTORY_LEN
    return out, phi


def encode_targets(phi, latest_xy, latest_yaw, target_xy, target_yaw) -> np.ndarray:
    """Training targets (B, K, 3) in network units from absolute future poses (B, K, 2), (B, K)."""
    c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
    d = np.asarray(target_xy, dtype=np.float64) - np.asarray(latest_xy, dtype=np.float64)[:, None, :]
    out = np.empty(d.shape[:2] + (3,), dtype=np.float32)
    out[..., 0] = (c * d[..., 0] + s * d[..., 1]) / OUT_UNIT
    out[..., 1] = (-s * d[..., 0] + c * d[..., 1]) / OUT_UNIT
    out[..., 2] = wrap(np.asarray(target_yaw) - np.asarray(latest_yaw)[:, None])
    return out


def decode_outputs(out: np.ndarray, phi: float, latest_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World planar positions (n, 2) and yaw changes (n,) from one history's outputs (n, 3)."""
    c, s = np.cos(phi), np.sin(phi)
    u, v = out[:, 0].astype(np.float64) * OUT_UNIT, out[:, 1].astype(np.float64) * OUT_UNIT
    xy = np.stack([latest_xy[0] + c * u - s * v, latest_xy[1] + s * u + c * v], axis=1)
    return xy, out[:, 2].astype(np.float64)


def right_aligned(history: PoseHistory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The last HISTORY_LEN frames of a history as (1, L, 2) positions, (1, L) yaws, (1,) count."""
    n = min(len(history), HISTORY_LEN)
    xy = np.zeros((1, HISTORY_LEN, 2))
    yaw = np.zeros((1, HISTORY_LEN))
    xy[0, HISTORY_LEN - n :] = history.poses[-n:, :2]
    yaw[0, HISTORY_LEN - n :] = quat_yaw(history.poses[-n:, 3:7])
    return xy, yaw, np.array([n])


def yaw_rotate(quat: np.ndarray, dyaw: np.ndarray) -> np.ndarray:
    """(n, 4): rotation about world z by dyaw (n,) composed before the orientation quat (4,)."""
    hz, hw = np.sin(dyaw / 2), np.cos(dyaw / 2)
    x, y, z, w = quat
    return np.stack([hw * x - hz * y, hw * y + hz * x, hw * z + hz * w, hw * w - hz * z], axis=1)


# ---------------------------------------------------------------- weights and forward pass


def silu(x: np.ndarray) -> np.ndarray:
    # exp's argument is clipped so float32 never overflows; below -80 the value is 0 either way
    return x / (1.0 + np.exp(-np.maximum(x, -80.0)))


@dataclass(frozen=True)
class MLPWeights:
    """The network's float32 layers as (weight (out, in), bias) pairs, SiLU between layers:
    encoder (last layer activated: the 128-d feature), head (last layer linear)."""

    encoder: tuple[tuple[np.ndarray, np.ndarray], ...]
    head: tuple[tuple[np.ndarray, np.ndarray], ...]
    meta: dict

    def encode(self, x: np.ndarray) -> np.ndarray:
        """(B, N_INPUTS) -> (B, FEATURE_DIM)."""
        for w, b in self.encoder:
            x = silu(x @ w.T + b)
        return x

    def decode(self, feature: np.ndarray, horizon: np.ndarray) -> np.ndarray:
        """One history's feature (FEATURE_DIM,) and horizons (n,) s -> outputs (n, 3).

        The first head layer is split into the feature's part (computed once) and the
        horizon's column, and the rest runs in chunks of HEAD_CHUNK rows: small enough that
        OpenBLAS keeps every product on one thread (it threads from 16 x 128 x 128
        multiply-adds up), since waking its threads costs milliseconds on a loaded machine.
        """
        (w0, b0), rest = self.head[0], self.head[1:]
        base = w0[:, :FEATURE_DIM] @ feature + b0
        z = silu(base[None, :] + (horizon.astype(np.float32) / np.float32(HORIZON_UNIT))[:, None] * w0[None, :, FEATURE_DIM])
        out = []
        for i in range(0, len(z), HEAD_CHUNK):
            c = z[i : i + HEAD_CHUNK]
            for j, (w, b) in enumerate(rest):
                c = c @ w.T + b
                if j < len(rest) - 1:
                    c = silu(c)
            out.append(c)
        return out[0] if len(out) == 1 else np.concatenate(out) if out else np.zeros((0, 3), np.float32)

    def save(self, path: Path) -> None:
        arrays = {f"encoder.{i}.{k}": a for i, layer in enumerate(self.encoder) for k, a in zip("wb", layer)}
        arrays |= {f"head.{i}.{k}": a for i, layer in enumerate(self.head) for k, a in zip("wb", layer)}
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as f:  # savez would append ".npz" to a name without it
            np.savez(f, meta=np.array(json.dumps(self.meta, sort_keys=True)), **arrays)

    @classmethod
    def load(cls, path) -> "MLPWeights":
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                layers = {k: np.ascontiguousarray(z[k], dtype=np.float32) for k in z.files if k != "meta"}
        except FileNotFoundError:
            raise WeightsError(f"predictor weights {path} not found (train them with `dgbench train predictor`)") from None
        except Exception as e:  # a truncated or foreign file: zip, pickle or JSON errors
            raise WeightsError(f"predictor weights {path} are unreadable: {type(e).__name__}: {e}") from None
        if meta.get("format") != FORMAT:
            raise WeightsError(f"predictor weights {path} have format {meta.get('format')!r}; this dgbench reads {FORMAT}")

        def part(name):
            n = len({k.split(".")[1] for k in layers if k.startswith(name + ".")})
            try:
                return tuple((layers[f"{name}.{i}.w"], layers[f"{name}.{i}.b"]) for i in range(n))
            except KeyError as e:
                raise WeightsError(f"predictor weights {path} lack layer {e}") from None

        w = cls(part("encoder"), part("head"), meta)
        if not w.encoder or not w.head or w.encoder[0][0].shape[1] != N_INPUTS or w.encoder[-1][0].shape[0] != FEATURE_DIM \
                or w.head[0][0].shape[1] != FEATURE_DIM + 1 or w.head[-1][0].shape[0] != 3:
            raise WeightsError(f"predictor weights {path} do not fit the {N_INPUTS}-input, {FEATURE_DIM}-d feature network")
        return w


def shipped_weights_path() -> Path:
    return Path(str(resources.files("dgbench") / "data" / WEIGHTS_FILE))


# ---------------------------------------------------------------- the predictor


class MLPPredictor:
    """The learned predictor, numpy forward pass on the CPU (see the module docstring)."""

    name = "mlp"

    def __init__(self, weights: MLPWeights | None = None):
        self.weights = weights if weights is not None else MLPWeights.load(shipped_weights_path())

    def predict(self, history: PoseHistory, now: float, look_ahead) -> np.ndarray:
        la = np.atleast_1d(np.asarray(look_ahead, dtype=float))
        if len(history) == 0:
            raise ValueError("cannot predict from an empty history")
        feature, phi, last_xy, z = self._encoded(history)
        horizon = (now - history.times[-1]) + la
        out = self.weights.decode(feature, horizon.astype(np.float32))
        pos_xy, dyaw = decode_outputs(out, phi, last_xy)
        quat = yaw_rotate(history.latest[3:7], dyaw)
        return np.column_stack([pos_xy, np.full(len(la), z), quat])

    def _encoded(self, history: PoseHistory) -> tuple[np.ndarray, float, np.ndarray, float]:
        """The history's feature, frame angle, latest planar position and height, computed once
        per history: perception keeps one history per 16 Hz frame, and the iterations within a
        frame (a few ms each under the virtual clock) and their tools predict from it many times."""
        hit = history.memo.get("mlp")
        if hit is None or hit[0] is not self.weights:
            xy, yaw, n = right_aligned(history)
            x, phi = history_features(xy, yaw, n)
            hit = history.memo["mlp"] = (self.weights, self.weights.encode(x)[0], float(phi[0]), xy[0, -1],
                                         history.poses[-Z_FRAMES:, 2].mean())
        return hit[1:]


def default_predictor() -> MLPPredictor:
    """The learned predictor with the weights shipped in the package."""
    return MLPPredictor()
