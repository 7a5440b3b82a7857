"""Training the learned pose predictor: the loop, checkpoints and export (the torch network is
`dgbench.pipeline.predictor_net`).

The network is the paper's: a fully connected encoder from the history to a 128-d feature,
the horizon appended, a fully connected head to the pose (`learned_predictor` documents the
representation). Each history is trained at several horizons through one encoder pass.

The loss is the mean Euclidean position error in cm (the quantity the evaluation reports,
and less dominated by the longest horizons than a squared error) plus the yaw error, 0.1 rad
weighing as 1 cm. Linear trajectories weigh 3 times the others: in the first seconds of an
episode a straight history cannot tell a linear path from the first straight leg of a
rectangular one (or a sinusoid near its inflection), and an unweighted network hedges between
"straight on" and "turn soon", which on linear paths was worse than constant velocity (in a
trial run, 16 cm more error at 8 s for histories of 1-3 s, enough to lose on the mean). With the weight the hedge falls on the
straight continuation, as constant velocity's would; longer histories are unambiguous and
the weight costs the curved paths little there. Adam with a warm-up and cosine decay of the learning rate, computed from
the step number so that a resumed run continues exactly: batch order and perception noise
are drawn per epoch from (seed, epoch), the network's initialisation from the seed, and one
thread keeps torch's arithmetic deterministic on the CPU.

A checkpoint (`last.pt` in the checkpoint folder) is written atomically after every epoch;
`resume=True` continues from it, refusing one made with another configuration.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..pipeline.learned_predictor import FORMAT, OUT_UNIT, MLPWeights
from ..pipeline.predictor_net import PosePredictorNet
from ..seeding import derive_seed
from .predictor_data import DataSpec, PredictorData, generate, make_batch

CHECKPOINT = "last.pt"


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, unreadable or from another configuration; names the file."""


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    epochs: int = 60
    batch_size: int = 256
    lr: float = 2e-3
    warmup_steps: int = 500
    weight_decay: float = 1e-5
    hidden: int = 128
    yaw_cm_per_rad: float = 10.0
    kind_weights: tuple[float, ...] = (3.0, 1.0, 1.0, 1.0)  # loss weight per trajectory type, in KINDS order
    train: DataSpec = DataSpec(trajectories_per_kind=5000, histories_per_trajectory=12, horizons_per_history=8, split="train")
    val: DataSpec = DataSpec(trajectories_per_kind=200, histories_per_trajectory=4, horizons_per_history=8, split="val")

    def to_json(self) -> dict:
        return asdict(self)


def loss_terms(out: torch.Tensor, y: torch.Tensor, weight: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(position error cm, yaw error rad), each averaged over horizons and (weighted) histories."""
    d = out[..., :2] - y[..., :2]
    pos_cm = torch.sqrt((d * d).sum(-1) + 1e-8) * (OUT_UNIT * 100)
    yaw = (out[..., 2] - y[..., 2]).abs()
    if weight is None:
        return pos_cm.mean(), yaw.mean()
    w = weight[:, None] / (weight.sum() * out.shape[1])
    return (pos_cm * w).sum(), (yaw * w).sum()


def lr_at(step: int, total: int, config: TrainConfig) -> float:
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    frac = (step - config.warmup_steps) / max(total - config.warmup_steps, 1)
    return config.lr * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0)))


@dataclass(frozen=True)
class EpochReport:
    epoch: int
    train_loss: float  # cm-equivalent, mean over the epoch, with the kind weights
    val_position_cm: float
    val_yaw_rad: float
    seconds: float


@dataclass
class TrainResult:
    weights: MLPWeights
    reports: list[EpochReport] = field(default_factory=list)
    wall_seconds: float = 0.0  # this run, data generation included
    resumed_from: int = 0  # epochs done before this run


def _batches(n: int, batch_size: int, rng: np.random.Generator):
    order = rng.permutation(n)
    for i in range(0, n - batch_size + 1, batch_size):  # the ragged tail is dropped
        yield order[i : i + batch_size]


def _validate(net: PosePredictorNet, val: tuple[torch.Tensor, ...], config: TrainConfig) -> tuple[float, float]:
    x, h, y = val
    with torch.no_grad():
        pos, yaw = loss_terms(net(x, h), y)
    return float(pos), float(yaw)


def _save_checkpoint(path: Path, state: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> dict:
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path} to resume from")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
        for key in ("config", "epoch", "model", "optimizer", "reports", "step"):
            state[key]
    except Exception as e:
        raise CheckpointError(f"checkpoint {path} is unreadable: {type(e).__name__}: {e}") from None
    return state


def train(config: TrainConfig, checkpoint_dir: Path, resume: bool = False,
          on_data: Callable[[int, int], None] | None = None,
          on_step: Callable[[int, int, float], None] | None = None,
          on_epoch: Callable[[EpochReport], None] | None = None) -> TrainResult:
    """Trains (or resumes) and returns the final weights.

    Callbacks: `on_data(done, total)` trajectories generated, `on_step(step, total, loss)`,
    `on_epoch(report)`.
    """
    t0 = time.perf_counter()
    torch.set_num_threads(1)
    torch.manual_seed(config.seed)
    ckpt_path = checkpoint_dir / CHECKPOINT
    state = None
    if resume:
        state = load_checkpoint(ckpt_path)
        if state["config"] != config.to_json():
            differ = sorted(k for k in set(state["config"]) | set(config.to_json()) if state["config"].get(k) != config.to_json().get(k))
            raise CheckpointError(f"checkpoint {ckpt_path} was made with another configuration (differs in {', '.join(differ)}); "
                                  "resume with the options of that run")

    total_traj = (config.train.trajectories_per_kind + config.val.trajectories_per_kind) * 4
    done = [0]

    def data_progress(n):
        done[0] += n
        if on_data:
            on_data(done[0], total_traj)

    data: PredictorData = generate(config.train, data_progress)
    val_data = generate(config.val, data_progress)
    vb = make_batch(val_data, np.arange(len(val_data)), np.random.default_rng(derive_seed("predictor-train", config.seed, "val-noise")))
    val = (torch.from_numpy(vb.x), torch.from_numpy(vb.horizon), torch.from_numpy(vb.y))

    net = PosePredictorNet(config.hidden)
    kind_weight = torch.tensor(config.kind_weights, dtype=torch.float32)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    reports: list[EpochReport] = []
    start_epoch, step = 0, 0
    if state is not None:
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        reports = [EpochReport(**r) for r in state["reports"]]
        start_epoch, step = state["epoch"], state["step"]
    steps_per_epoch = len(data) // config.batch_size
    total = steps_per_epoch * config.epochs

    for epoch in range(start_epoch, config.epochs):
        te = time.perf_counter()
        rng = np.random.default_rng(derive_seed("predictor-train", config.seed, "epoch", epoch))
        net.train()
        running = 0.0
        for idx in _batches(len(data), config.batch_size, rng):
            b = make_batch(data, idx, rng)
            for g in opt.param_groups:
                g["lr"] = lr_at(step, total, config)
            out = net(torch.from_numpy(b.x), torch.from_numpy(b.horizon))
            pos, yaw = loss_terms(out, torch.from_numpy(b.y), kind_weight[torch.from_numpy(b.kind.astype(np.int64))])
            loss = pos + config.yaw_cm_per_rad * yaw
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            value = loss.item()
            running += value
            if on_step:
                on_step(step, total, value)
        net.eval()
        vpos, vyaw = _validate(net, val, config)
        report = EpochReport(epoch + 1, running / max(steps_per_epoch, 1), vpos, vyaw, time.perf_counter() - te)
        reports.append(report)
        _save_checkpoint(ckpt_path, {"config": config.to_json(), "epoch": epoch + 1, "step": step, "model": net.state_dict(),
                                     "optimizer": opt.state_dict(), "reports": [asdict(r) for r in reports]})
        if on_epoch:
            on_epoch(report)

    net.eval()
    meta = {"format": FORMAT, "config": config.to_json(), "epochs": [asdict(r) for r in reports],
            "train_histories": len(data), "train_samples": int(data.horizon.size), "val_histories": len(val_data),
            "torch": torch.__version__, "python": platform.python_version()}
    return TrainResult(net.to_weights(meta), reports, time.perf_counter() - t0, start_epoch)


def export(result: TrainResult, out: Path, command: str) -> tuple[Path, Path]:
    """Writes the weights (.npz) and a JSON record beside them: how they were made and how well they fit."""
    import hashlib

    meta = dict(result.weights.meta)
    meta["command"] = command
    meta["wall_seconds_last_run"] = round(result.wall_seconds, 1)
    meta["resumed_from_epoch"] = result.resumed_from
    w = MLPWeights(result.weights.encoder, result.weights.head, meta)
    w.save(out)
    last = result.reports[-1] if result.reports else None
    record = {
        "weights": out.name,
        "sha256": hashlib.sha256(out.read_bytes()).hexdigest(),
        "bytes": out.stat().st_size,
        "parameters": int(sum(a.size for layer in w.encoder + w.head for a in layer)),
        "command": command,
        "seed": result.weights.meta["config"]["seed"],
        "train_histories": meta["train_histories"],
        "train_samples": meta["train_samples"],
        "final_train_loss_cm": None if last is None else round(last.train_loss, 4),
        "final_val_position_error_cm": None if last is None else round(last.val_position_cm, 4),
        "final_val_yaw_error_rad": None if last is None else round(last.val_yaw_rad, 5),
        "wall_seconds_last_run": meta["wall_seconds_last_run"],
        "resumed_from_epoch": result.resumed_from,
        "torch": meta["torch"],
        "config": meta["config"],
    }
    meta_path = out.with_suffix(".json")
    meta_path.write_text(json.dumps(record, indent=2) + "\n")
    return out, meta_path
