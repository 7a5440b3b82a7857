"""Evaluation of the pose predictors: position error against look-ahead, per trajectory type.

Cases: trajectory i of a kind draws from `eval_seed("predictor/<kind>", seed, i)` (the
evaluation seed space, never used for training), gives one history ending at a frame drawn
uniformly over the trajectory, built by the benchmark's own `Perception` (so exactly its
noise), and a query time `now` up to one frame period after that frame, as in an episode.
Every predictor answers each case with one batched call over the look-ahead grid. The error
at look-ahead t is the 3-d distance between the predicted and the true position at now + t,
counted only while now + t is inside the trajectory (an episode ends when the conveyor stops);
so the cases at large t are the ones not near their path's end.

Timing: the median over repeated calls on one full (12 s) history, for a single look-ahead
(an episode's call) and for the full range at 0.1 s steps (81 look-aheads, one batched call),
torch on one thread as in a benchmark worker. Wall-clock numbers: they depend on the machine
and its load, and the benchmark's virtual clock charges a frozen cost instead.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..geometry import yaw_quat
from ..pipeline.kalman import KalmanPredictor
from ..pipeline.learned_predictor import (
    Z_FRAMES,
    MLPPredictor,
    MLPWeights,
    decode_outputs,
    history_features,
    right_aligned,
    yaw_rotate,
)
from ..pipeline.perception import HISTORY_LEN, PERIOD, RATE_HZ, Perception, PoseHistory
from ..pipeline.predictor import MAX_LOOK_AHEAD, ConstantVelocity, Predictor
from ..scenario.trajectory import KINDS, Trajectory
from ..seeding import eval_seed, rng_for
from .predictor_data import draw_trajectory, trajectory_seed

TABLE_LOOK_AHEADS = np.arange(0.0, MAX_LOOK_AHEAD + 1e-9, 1.0)
PLOT_LOOK_AHEADS = np.arange(0.0, MAX_LOOK_AHEAD + 1e-9, 0.25)
FULL_RANGE = np.linspace(0.0, MAX_LOOK_AHEAD, 81)
CURVED = ("sinusoidal", "rectangular", "circular")
GOAL_FROM = 2.0  # s: the goal asks the MLP to win at every look-ahead from here
HISTORY_BINS = ((0.0, 1.0), (1.0, 3.0), (3.0, 6.0), (6.0, 12.0), (12.0, 12.1))  # s of history, [lo, hi)


@dataclass(frozen=True)
class Case:
    kind: str
    trajectory: Trajectory
    history: PoseHistory
    now: float


@dataclass(frozen=True)
class ErrorRow:
    predictor: str
    kind: str
    look_ahead: float
    mean_mm: float
    p90_mm: float
    n: int


@dataclass(frozen=True)
class HistoryRow:
    """Errors of the cases whose history spans [history_from, history_to) s (the episode's
    first seconds are where the predictors differ least and the benchmark calls them most)."""

    predictor: str
    kind: str
    history_from: float
    history_to: float
    look_ahead: float
    mean_mm: float
    p90_mm: float
    n: int


@dataclass(frozen=True)
class Timing:
    predictor: str
    per_call_us: float
    full_range_us: float  # one call for FULL_RANGE's 81 look-aheads


@dataclass(frozen=True)
class EvalReport:
    rows: list[ErrorRow]
    by_history: list[HistoryRow]
    timings: list[Timing]
    goal: dict
    cases_per_kind: int
    seed: int
    seconds: float


def make_case(kind: str, seed: int) -> Case:
    traj, object_yaw = draw_trajectory(seed, kind)
    rng = rng_for(seed, "history")
    last = int(rng.integers(0, int(np.floor(traj.duration * RATE_HZ)) + 1))
    perception = Perception(rng_for(seed, "perception"))
    for f in range(max(0, last - HISTORY_LEN + 1), last + 1):
        t = f / RATE_HZ
        perception.observe(t, traj.position(t), yaw_quat(float(traj.heading(t)) + object_yaw))
    now = last / RATE_HZ + float(rng.uniform(0.0, PERIOD))
    return Case(kind, traj, perception.history(), now)


def eval_cases(per_kind: int, seed: int = 0) -> list[Case]:
    """The evaluation set: per_kind cases of every trajectory type, from the eval seed space."""
    return [make_case(kind, eval_seed(f"predictor/{kind}", seed, i)) for kind in KINDS for i in range(per_kind)]


def holdout_cases(per_kind: int) -> list[Case]:
    """Cases like `eval_cases` from the training space's validation split (for tuning)."""
    return [make_case(kind, trajectory_seed("val", kind, 10_000 + i)) for kind in KINDS for i in range(per_kind)]


def case_errors(predictor: Predictor, cases: list[Case], look_aheads: np.ndarray) -> np.ndarray:
    """(cases, look-aheads) position errors in m; NaN past the end of a case's trajectory."""
    out = np.full((len(cases), len(look_aheads)), np.nan)
    for i, c in enumerate(cases):
        pred = predictor.predict(c.history, c.now, look_aheads)
        t = c.now + look_aheads
        inside = t <= c.trajectory.duration
        err = np.linalg.norm(pred[:, :3] - c.trajectory.position(t), axis=1)
        out[i, inside] = err[inside]
    return out


def error_rows(name: str, cases: list[Case], errors: np.ndarray, look_aheads: np.ndarray) -> list[ErrorRow]:
    kinds = np.array([c.kind for c in cases])
    rows = []
    for kind in KINDS:
        e = errors[kinds == kind]
        for j, la in enumerate(look_aheads):
            v = e[:, j][~np.isnan(e[:, j])]
            rows.append(ErrorRow(name, kind, float(la), float(v.mean() * 1e3), float(np.percentile(v, 90) * 1e3), int(len(v))))
    return rows


def history_rows(name: str, cases: list[Case], errors: np.ndarray, look_aheads: np.ndarray) -> list[HistoryRow]:
    kinds = np.array([c.kind for c in cases])
    span = np.array([len(c.history) for c in cases]) / RATE_HZ
    rows = []
    for kind in KINDS:
        for lo, hi in HISTORY_BINS:
            e = errors[(kinds == kind) & (span >= lo) & (span < hi)]
            for j, la in enumerate(look_aheads):
                v = e[:, j][~np.isnan(e[:, j])]
                if len(v):
                    rows.append(HistoryRow(name, kind, lo, hi, float(la), float(v.mean() * 1e3),
                                           float(np.percentile(v, 90) * 1e3), int(len(v))))
    return rows


def goal_check(rows: list[ErrorRow]) -> dict:
    """MLP below constant velocity (mean error) at every look-ahead >= 2 s on curved paths,
    no worse on linear; with the worst margin per kind."""
    by = {(r.predictor, r.kind, r.look_ahead): r for r in rows}
    out = {}
    for kind in KINDS:
        las = sorted({r.look_ahead for r in rows if r.kind == kind and r.look_ahead >= GOAL_FROM - 1e-9})
        ratios = [by[("mlp", kind, la)].mean_mm / by[("constant_velocity", kind, la)].mean_mm for la in las]
        worst = max(ratios)
        out[kind] = {"worst_ratio_mlp_over_cv": round(worst, 4),
                     "met": bool(worst < 1.0) if kind in CURVED else bool(worst <= 1.0)}
    out["all_met"] = all(v["met"] for v in out.values())
    return out


def time_call(fn: Callable[[], object], min_seconds: float = 0.3, repeat: int = 5) -> float:
    """Median seconds per call over `repeat` rounds of at least min_seconds each."""
    fn()
    n = 1
    while True:
        t = time.perf_counter()
        for _ in range(n):
            fn()
        if time.perf_counter() - t >= min_seconds / repeat:
            break
        n *= 2
    rounds = []
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        rounds.append((time.perf_counter() - t) / n)
    return float(np.median(rounds))


class TorchPredictor:
    """The same network run by torch (for comparing inference cost and checking equality)."""

    name = "mlp_torch"

    def __init__(self, weights: MLPWeights):
        import torch

        from ..pipeline.predictor_net import PosePredictorNet

        torch.set_num_threads(1)
        self.torch = torch
        self.net = PosePredictorNet.from_weights(weights).eval()

    def predict(self, history: PoseHistory, now: float, look_ahead) -> np.ndarray:
        torch = self.torch
        la = np.atleast_1d(np.asarray(look_ahead, dtype=float))
        xy, yaw, n = right_aligned(history)
        x, phi = history_features(xy, yaw, n)
        h = ((now - history.times[-1]) + la).astype(np.float32)[None, :]
        with torch.inference_mode():
            out = self.net(torch.from_numpy(x), torch.from_numpy(h))[0].numpy()
        pos_xy, dyaw = decode_outputs(out, float(phi[0]), xy[0, -1])
        z = history.poses[-Z_FRAMES:, 2].mean()
        return np.column_stack([pos_xy, np.full(len(la), z), yaw_rotate(history.latest[3:7], dyaw)])


def timings(predictors: list[Predictor], history: PoseHistory, now: float) -> list[Timing]:
    out = []
    for p in predictors:
        one = time_call(lambda: p.predict(history, now, [2.0]))
        full = time_call(lambda: p.predict(history, now, FULL_RANGE))
        out.append(Timing(p.name, one * 1e6, full * 1e6))
    return out


def plot(rows: list[ErrorRow], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"mlp": "tab:green", "constant_velocity": "tab:blue", "kalman": "tab:orange"}
    labels = {"mlp": "MLP (learned)", "constant_velocity": "constant velocity", "kalman": "Kalman (CV model)"}
    fig, axes = plt.subplots(1, len(KINDS), figsize=(16, 4.2))
    for ax, kind in zip(axes, KINDS):
        for name in colours:
            rs = sorted((r for r in rows if r.predictor == name and r.kind == kind), key=lambda r: r.look_ahead)
            if not rs:
                continue
            la = [r.look_ahead for r in rs]
            ax.plot(la, [r.mean_mm / 10 for r in rs], color=colours[name], label=f"{labels[name]} mean")
            ax.plot(la, [r.p90_mm / 10 for r in rs], color=colours[name], ls="--", lw=1, label=f"{labels[name]} p90")
        ax.set_title(kind)
        ax.set_xlabel("look-ahead (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("position error (cm)")
    axes[-1].legend(fontsize=8, loc="upper left")
    fig.suptitle("dgbench pose predictors: position error vs look-ahead (evaluation seed space)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def evaluate(weights: MLPWeights, per_kind: int = 500, seed: int = 0,
             progress: Callable[[int, int], None] | None = None) -> EvalReport:
    """Errors of MLP, constant velocity and Kalman on the evaluation set, and their timings."""
    t0 = time.perf_counter()
    cases = eval_cases(per_kind, seed)
    mlp = MLPPredictor(weights)
    predictors: list[Predictor] = [mlp, ConstantVelocity(), KalmanPredictor()]
    rows: list[ErrorRow] = []
    grid = np.union1d(PLOT_LOOK_AHEADS, TABLE_LOOK_AHEADS)
    by_history: list[HistoryRow] = []
    whole = np.isin(grid, TABLE_LOOK_AHEADS)
    for k, p in enumerate(predictors):
        errors = case_errors(p, cases, grid)
        rows += error_rows(p.name, cases, errors, grid)
        by_history += history_rows(p.name, cases, errors[:, whole], grid[whole])
        if progress:
            progress(k + 1, len(predictors))
    full = next(c for c in cases if len(c.history) == HISTORY_LEN)
    tm = timings(predictors + [TorchPredictor(weights)], full.history, full.now)
    table_rows = [r for r in rows if np.isclose(r.look_ahead, np.round(r.look_ahead))]
    return EvalReport(rows, by_history, tm, goal_check(table_rows), per_kind, seed, time.perf_counter() - t0)


def write(report: EvalReport, out_dir: Path, plot_path: Path | None, meta: dict) -> list[Path]:
    """errors.csv and errors.parquet (every look-ahead of the plot grid), errors_by_history.csv
    (whole seconds, by history length), summary.json (the table at whole seconds, the goal
    check, timings, how it was made), and the plot."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    out_dir.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pylist([asdict(r) for r in report.rows])
    pq.write_table(table, out_dir / "errors.parquet")
    pacsv.write_csv(table, out_dir / "errors.csv")
    pacsv.write_csv(pa.Table.from_pylist([asdict(r) for r in report.by_history]), out_dir / "errors_by_history.csv")
    whole = [asdict(r) for r in report.rows if float(r.look_ahead).is_integer()]
    summary = {"cases_per_kind": report.cases_per_kind, "seed": report.seed, "seed_space": "eval (predictor/<kind>)",
               "goal": report.goal, "timings_us": [asdict(t) for t in report.timings], "table": whole,
               "seconds": round(report.seconds, 1), **meta}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    paths = [out_dir / "errors.parquet", out_dir / "errors.csv", out_dir / "errors_by_history.csv", out_dir / "summary.json"]
    if plot_path is not None:
        plot(report.rows, plot_path)
        paths.append(plot_path)
    return paths


def tune_kalman(per_kind: int = 200, grid=(1e-6, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3)) -> dict[float, float]:
    """Mean position error (m) over kinds and look-aheads 0-8 s for each acceleration density,
    on the training space's validation split."""
    cases = holdout_cases(per_kind)
    return {q: float(np.nanmean(case_errors(KalmanPredictor(q), cases, TABLE_LOOK_AHEADS))) for q in grid}
