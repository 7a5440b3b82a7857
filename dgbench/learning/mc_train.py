"""Training the meta-controller (`dgbench train mc`): vectorized PPO, resumable, logged, plotted.

Variants (paper, Sec. "Baselines"): ``tl`` controls both T_L and T_T (MC(T+L)); ``t`` controls
the time budget T_T with the look-ahead fixed (MC(T)); ``l`` the look-ahead T_L with the time
budget fixed (MC(L)). `VariantAction` is the action wrapper: the policy outputs 1 or 2 values
and the environment always receives (T_L, T_T). The fixed value comes from an explicit option
or from the grid search's tuned file; without either the run refuses to start. A resumed run
keeps the checkpoint's fixed value (and its PPO settings; ``n_steps`` then has no effect).

Where the policy starts (``init_mean``, recorded in the checkpoint): ``tuned`` (the default)
puts the action means at the grid search's tuned pair (its controlled values), so that the
first policy is grid search's and training learns when to depart from it; ``centre`` at the
middle of the action box. The paper does not say; a warm start matters when the schedule is
compressed, as the paper's 150,000 episodes are out of reach on a few cores. Checkpoints made
before the option existed started at the centre.

A run folder (default ``results/training/mc_<variant>/seed_<S>/``) holds ``checkpoint.zip``
(SB3's file, plus ``dgbench_mc.json`` inside it: variant, fixed values, episodes, steps, the
wall seconds spent collecting rollouts and in PPO's updates, and the CPU seconds of the learner
and its workers, `cpu_seconds`: the core-seconds the training cost on a shared machine, since
episode `cpu_seconds_from_episode`, 0 but for runs begun before the field existed),
``episodes.parquet`` (one row per finished episode: index, outcome, success, steps, wall time,
std, running success rate over the past 1,000 episodes) and ``training_curve.png`` one level
up (over all seed folders). Both files are written to a temporary name and renamed, at the
end of every rollout and of the run, so killing the run loses at most the current rollout,
and the log is cut back to the checkpoint's episode count on resume (the two always agree).
Every 1,000 episodes a slim snapshot (`export_actor`: the policy and the record, no optimizer
state) goes to ``snapshots/episode_NNNNNNN.zip``, so that a checkpoint can be chosen after
training; `dgbench train export-mc` copies one, slim, to the package's ``data/mc/<variant>.zip``,
which the mc agents load by default.

Workers: with ``workers=1`` the environment lives in this process (`DummyVecEnv`: each
episode already runs in a forked child); with more, SB3's `SubprocVecEnv` starts them with
``forkserver`` (a clean process, not a fork of one holding torch threads), each building its
own `MetaControlEnv`; with ``executor="ray"`` they are Ray actors (`ray_vec_env.RayVecEnv`), the
same training on a cluster. Scenes: each (re)start seeds the environments from (seed, episodes
so far), so a resumed run does not replay the scenes it has already seen. A run stops at
``episodes`` finished episodes (or ``max_steps`` steps); an episode cut off by the stop is not
logged, and a resumed run starts new episodes.
"""

from __future__ import annotations

import io
import json
import os
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from .. import __version__
from ..api import ACTION_HIGH, ACTION_LOW
from .mc_record import RECORD_NAME

VARIANTS = ("t", "l", "tl")
INIT_MEANS = ("tuned", "centre")  # where the policy's action means start (TrainConfig.init_mean)
CONTROLS = {"tl": (0, 1), "t": (1,), "l": (0,)}  # which of (T_L, T_T) each variant's policy outputs
META_NAME = RECORD_NAME
RUNNING = 1000  # the paper's running success window, episodes
LOG_COLUMNS = ("episode", "outcome", "success", "steps", "wall_time", "std", "running_success")


class TrainingError(RuntimeError):
    """A training run that cannot start or resume; the message says what is wrong and the fix."""


def default_out(variant: str, seed: int) -> Path:
    return Path("results") / "training" / f"mc_{variant}" / f"seed_{seed}"


def resolve_fixed(variant: str, look_ahead: float | None = None, time_budget: float | None = None) -> dict[str, float]:
    """The fixed (uncontrolled) value of a variant: the explicit option, else the grid search's tuned file."""
    if variant not in VARIANTS:
        raise TrainingError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
    need = {"t": "look_ahead", "l": "time_budget", "tl": None}[variant]
    if need is None:
        return {}
    given = look_ahead if need == "look_ahead" else time_budget
    if given is None:
        from ..api.tuned import COMMANDS, TunedFileError, default_path, read

        path = default_path("grid_search")
        option = "--fixed-look-ahead" if need == "look_ahead" else "--fixed-time-budget"
        if not path.exists():
            raise TrainingError(f"mc_{variant} needs a fixed {need.replace('_', ' ')}: pass {option} SECONDS, "
                                f"or make {path} with `{COMMANDS['grid_search']}`")
        try:
            tuned = read(path, "grid_search")
        except TunedFileError as e:
            raise TrainingError(f"mc_{variant}: {e} (or pass {option} SECONDS)") from None
        given = getattr(tuned, need)
    index = 0 if need == "look_ahead" else 1
    if not ACTION_LOW[index] <= float(given) <= ACTION_HIGH[index]:
        raise TrainingError(f"fixed {need}={given} is outside [{ACTION_LOW[index]:g}, {ACTION_HIGH[index]:g}] s")
    return {need: float(given)}


def resolve_mean_init(variant: str, how: str) -> list[float] | None:
    """The policy's starting action means for `how` ("tuned": the grid search's tuned pair, the
    variant's controlled values; "centre": None, the box's centre)."""
    if how not in INIT_MEANS:
        raise TrainingError(f"unknown --init-mean {how!r}; expected one of {', '.join(INIT_MEANS)}")
    if how == "centre":
        return None
    from ..api.tuned import COMMANDS, TunedFileError, default_path, read

    path = default_path("grid_search")
    fix = f"make {path} with `{COMMANDS['grid_search']}`, or pass --init-mean centre"
    if not path.exists():
        raise TrainingError(f"mc_{variant} starts its policy at the grid search's tuned pair: {fix}")
    try:
        tuned = read(path, "grid_search")
    except TunedFileError as e:
        raise TrainingError(f"mc_{variant}: {e} ({fix})") from None
    pair = (tuned.look_ahead, tuned.time_budget)
    return [float(pair[i]) for i in CONTROLS[variant]]


class VariantAction(gym.ActionWrapper):
    """The policy's 1 or 2 controlled values -> the environment's (T_L, T_T), the rest fixed."""

    def __init__(self, env: gym.Env, variant: str, fixed: dict[str, float]):
        super().__init__(env)
        self.controls = CONTROLS[variant]
        full = np.array([fixed.get("look_ahead", np.nan), fixed.get("time_budget", np.nan)], np.float32)
        missing = [i for i in range(2) if i not in self.controls and not np.isfinite(full[i])]
        if missing:
            raise TrainingError(f"VariantAction({variant!r}): no fixed value for {['look_ahead', 'time_budget'][missing[0]]}")
        self._full = full
        idx = list(self.controls)
        self.action_space = gym.spaces.Box(env.action_space.low[idx], env.action_space.high[idx], dtype=np.float32)

    def action(self, action):
        out = self._full.copy()
        out[list(self.controls)] = np.asarray(action, np.float32).reshape(len(self.controls))
        return out


def make_env(variant: str, fixed: dict[str, float], setup: str = "blocks_3_6") -> gym.Env:
    """One worker's environment (module-level so that forkserver workers can pickle the factory)."""
    from .env import MetaControlEnv

    env = MetaControlEnv(setup)
    return env if variant == "tl" else VariantAction(env, variant, fixed)


class _EnvFactory:
    def __init__(self, variant, fixed, setup):
        self.args = (variant, fixed, setup)

    def __call__(self):
        import torch

        torch.set_num_threads(1)
        return make_env(*self.args)


@dataclass(frozen=True)
class TrainConfig:
    variant: str
    episodes: int  # total finished episodes to reach (a resumed run counts the ones already done)
    workers: int = 1
    seed: int = 0
    out: Path | None = None
    fixed: dict | None = None  # explicit fixed values ({"look_ahead": s} / {"time_budget": s}); else the tuned file
    setup: str = "blocks_3_6"
    n_steps: int | None = None  # per worker per rollout (default: ppo.PPO_DEFAULTS)
    batch_size: int | None = None
    max_steps: int | None = None  # stop once the model has taken this many steps in all (tests, smoke runs)
    std_every: int | None = None  # episodes per 0.05 step of the std (None: the paper's 5,000, or the checkpoint's)
    init_mean: str | None = None  # "tuned" or "centre" (INIT_MEANS; None: the checkpoint's, else "tuned")
    executor: str = "local"  # "ray": the environments are Ray actors (learning.ray_vec_env), on `address` or a local instance
    address: str | None = None

    @property
    def folder(self) -> Path:
        return Path(self.out) if self.out is not None else default_out(self.variant, self.seed)


@dataclass(frozen=True)
class TrainResult:
    folder: Path
    episodes: int
    steps: int
    resumed_from: int  # steps of the checkpoint it resumed from (0 for a fresh run)
    success_rate: float  # over the last RUNNING episodes


def training_benchmark_version(setup: str) -> str:
    """The benchmark version of the episodes a run trains on: its setup's suite, the default cost
    model (the environment's), this dgbench."""
    from ..pipeline.clock import COST_MODEL
    from ..runner import benchmark_version
    from ..scenario.suites import load_setup

    return benchmark_version(load_setup(setup).checksum, COST_MODEL.version)


def command_of(config: TrainConfig, fixed: dict, every: int, init_mean: str = "centre") -> str:
    """The `dgbench train mc` command that trains (or resumes) this run, its fixed value spelled
    out; the folder and executor are left out (the weights do not depend on them; the workers,
    whose seeds they do depend on, are not)."""
    cmd = f"dgbench train mc --variant {config.variant} --episodes {config.episodes} --seed {config.seed} --std-every {every}"
    for name in ("look_ahead", "time_budget"):
        if name in fixed:
            cmd += f" --fixed-{name.replace('_', '-')} {fixed[name]:g}"
    return cmd + f" --init-mean {init_mean} --workers {config.workers}"


def _commit() -> str:
    """The git commit of this package's checkout, or "" outside one."""
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def read_meta(path: str | os.PathLike) -> dict:
    """The dgbench record inside a checkpoint zip."""
    with zipfile.ZipFile(path) as z:
        if META_NAME not in z.namelist():
            raise TrainingError(f"{path}: not a dgbench meta-controller checkpoint (no {META_NAME} inside)")
        return json.loads(z.read(META_NAME))


def _atomic_save(model, path: Path, meta: dict) -> None:
    import torch

    from .actor import ACTOR_FILE
    from .ppo import actor_state

    tmp = path.with_name(path.name + ".tmp")
    buf = io.BytesIO()
    model.save(buf)
    with open(tmp, "wb") as f:
        f.write(buf.getvalue())
    actor = io.BytesIO()
    torch.save(actor_state(model.policy), actor)
    with zipfile.ZipFile(tmp, "a") as z:
        z.writestr(META_NAME, json.dumps(meta, indent=1))
        z.writestr(ACTOR_FILE, actor.getvalue())  # the actor alone, as a plain state dict: what the agents load
    os.replace(tmp, path)


def cpu_seconds(vec) -> float | None:
    """CPU seconds (user + system) this process and its environment workers have used so far,
    the workers' finished episode processes included: what training costs in core-seconds,
    whatever else the machine runs. Read from /proc (Linux); None where it cannot be (another
    system, or Ray actors on other machines)."""
    import resource

    try:
        tick = os.sysconf("SC_CLK_TCK")
        total = time.process_time() + sum(getattr(resource.getrusage(resource.RUSAGE_CHILDREN), f) for f in ("ru_utime", "ru_stime"))
        for proc in getattr(vec, "processes", []):  # SubprocVecEnv's workers (children of a forkserver)
            with open(f"/proc/{proc.pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += sum(int(x) for x in fields[11:15]) / tick  # utime, stime, cutime, cstime
    except (OSError, ValueError, IndexError):
        return None
    return total


SNAPSHOT_EVERY = 1000  # episodes between the slim snapshots a run keeps (for choosing a checkpoint later)


def export_actor(checkpoint: str | os.PathLike, out: str | os.PathLike, note: dict | None = None) -> Path:
    """A slim copy of a checkpoint for shipping (the actor's plain state dict and the dgbench
    record, without SB3's policy, critic and optimizer); ``note`` is added to the record
    (e.g. where it came from). The mc agents read it like the full checkpoint."""
    from .actor import ACTOR_FILE

    shipped = (ACTOR_FILE, META_NAME)  # what an agent reads: the actor's plain weights and the record
    src, out = Path(checkpoint), Path(out)
    meta = read_meta(src)
    meta.update(note or {})
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as w:
        for name in shipped:
            w.writestr(name, json.dumps(meta, indent=1) if name == META_NAME else z.read(name))
    os.replace(tmp, out)
    return out


def snapshot_due(before: int, now: int, every: int = SNAPSHOT_EVERY) -> bool:
    """Whether the episode count crossed a multiple of `every` between two saves."""
    return now // every > before // every


def _running(success: np.ndarray) -> np.ndarray:
    c = np.concatenate([[0.0], np.cumsum(success, dtype=np.float64)])
    i = np.arange(1, len(success) + 1)
    return (c[i] - c[np.maximum(0, i - RUNNING)]) / np.minimum(i, RUNNING)


def _write_log(rows: list[dict], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = {k: [r[k] for r in rows] for k in LOG_COLUMNS[:-1]}
    cols["running_success"] = _running(np.asarray(cols["success"], np.float64)).tolist()
    table = pa.table({"episode": pa.array(cols["episode"], pa.int64()), "outcome": pa.array(cols["outcome"], pa.string()),
                      "success": pa.array(cols["success"], pa.bool_()), "steps": pa.array(cols["steps"], pa.int64()),
                      "wall_time": pa.array(cols["wall_time"], pa.float64()), "std": pa.array(cols["std"], pa.float64()),
                      "running_success": pa.array(cols["running_success"], pa.float64())})
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def read_log(path: str | os.PathLike) -> list[dict]:
    import pyarrow.parquet as pq

    t = pq.read_table(path).to_pydict()
    return [{k: t[k][i] for k in LOG_COLUMNS[:-1]} for i in range(len(t["episode"]))]


def _resume_or_start(config: TrainConfig, ckpt: Path, log_path: Path) -> tuple[dict | None, dict, int, str, list[float] | None, list[dict]]:
    """(meta, fixed, std_every, init_mean, mean_init, rows): the checkpoint's settings and episodes
    where `ckpt` exists (the config may only repeat them), else the config's and none."""
    from .ppo import STD_EVERY

    meta = read_meta(ckpt) if ckpt.exists() else None
    if meta is not None:
        if meta["variant"] != config.variant:
            raise TrainingError(f"{ckpt} is a mc_{meta['variant']} checkpoint, not mc_{config.variant}; use another --out")
        fixed = meta["fixed"]
        if config.fixed and any(abs(config.fixed.get(k, v) - v) > 1e-9 for k, v in fixed.items()):
            raise TrainingError(f"{ckpt} was trained with fixed {fixed}, not {config.fixed}; use another --out")
        every = int(meta.get("std_every", STD_EVERY))
        if config.std_every is not None and config.std_every != every:
            raise TrainingError(f"{ckpt} was trained with --std-every {every}, not {config.std_every}; "
                                "leave the option out to resume, or use another --out")
        init_mean = meta.get("init_mean", "centre")  # checkpoints from before the option started at the centre
        if config.init_mean is not None and config.init_mean != init_mean:
            raise TrainingError(f"{ckpt} was started with --init-mean {init_mean}, not {config.init_mean}; "
                                "leave the option out to resume, or use another --out")
        mean_init = meta.get("mean_init")
        rows = read_log(log_path)[: meta["episodes"]] if log_path.exists() else []
        if len(rows) != meta["episodes"]:
            raise TrainingError(f"{log_path} has {len(rows)} episodes but {ckpt} has {meta['episodes']}; the folder is damaged")
    else:
        given = config.fixed or {}
        fixed = resolve_fixed(config.variant, given.get("look_ahead"), given.get("time_budget"))
        every = STD_EVERY if config.std_every is None else int(config.std_every)
        if every < 1:
            raise TrainingError(f"--std-every {every}: expected at least 1 episode")
        init_mean = config.init_mean or "tuned"
        mean_init = resolve_mean_init(config.variant, init_mean)
        rows = []
    return meta, fixed, every, init_mean, mean_init, rows


def _vec_env(config: TrainConfig, fixed: dict):
    """The environments the run steps: Ray actors, one in this process, or a worker process each."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    factory = _EnvFactory(config.variant, fixed, config.setup)
    if config.executor == "ray":
        from .ray_vec_env import RayVecEnv

        return RayVecEnv([factory] * config.workers, config.address)
    if config.workers == 1:
        return DummyVecEnv([factory])
    return SubprocVecEnv([factory] * config.workers, start_method="forkserver")


def train(config: TrainConfig, on_episode=None) -> TrainResult:
    """Runs (or resumes) PPO until `config.episodes` episodes have finished; see the module docstring."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    from .ppo import McPolicy, StdSchedule, build_ppo, std_at, without_sb3_log

    torch.set_num_threads(1)
    if config.variant not in VARIANTS:
        raise TrainingError(f"unknown variant {config.variant!r}; expected one of {', '.join(VARIANTS)}")
    folder = config.folder
    ckpt, log_path = folder / "checkpoint.zip", folder / "episodes.parquet"
    meta, fixed, every, init_mean, mean_init, rows = _resume_or_start(config, ckpt, log_path)
    folder.mkdir(parents=True, exist_ok=True)
    done0 = len(rows)
    vec = _vec_env(config, fixed)
    env_seed = int(np.random.SeedSequence([config.seed, done0]).generate_state(1)[0] % 2**31)
    overrides = {k: v for k, v in (("n_steps", config.n_steps), ("batch_size", config.batch_size)) if v is not None}
    try:
        if meta is not None:
            model = without_sb3_log(PPO.load(ckpt, env=vec, device="cpu", custom_objects={"policy_class": McPolicy}))
            model.set_random_seed(env_seed)
        else:
            model = build_ppo(vec, env_seed, mean_init=mean_init, **overrides)
        steps0 = int(model.num_timesteps)
        schedule = StdSchedule(done0, every)
        t_start = time.time() - (rows[-1]["wall_time"] if rows else 0.0)  # wall time counts across resumes
        # Wall seconds collecting rollouts (environment steps and the policy's forward passes) and the
        # rest (PPO's updates, saving), summed across resumes: where training's time goes.
        spent = {k: float((meta or {}).get(k, 0.0)) for k in ("rollout_seconds", "update_seconds")}
        # Core-seconds: the record's so far, plus this process's and its workers' since they started,
        # counted from episode `cpu_from` (0, or the resume of a record from before the field).
        # On Ray the workers are elsewhere: unknown (None).
        if meta is not None and meta.get("cpu_seconds") is not None:
            cpu_before, cpu_from = float(meta["cpu_seconds"]), int(meta.get("cpu_seconds_from_episode", 0))
        else:
            cpu_before, cpu_from = 0.0, done0
        ray = config.executor == "ray"
        clock = {"mark": time.perf_counter()}
        counts = np.zeros(config.workers, np.int64)
        saved = [len(rows)]  # episodes at the last save
        commit = _commit()  # of the code this (resumed) run trains with
        version = training_benchmark_version(config.setup)

        def save():
            recent = [r["success"] for r in rows[-RUNNING:]]
            used = None if ray else cpu_seconds(vec)
            m = {"format": "dgbench.mc/1", "variant": config.variant, "fixed": fixed, "episodes": len(rows),
                 "steps": int(model.num_timesteps), "seed": config.seed, "setup": config.setup, "std_every": every,
                 "controls": [["look_ahead", "time_budget"][i] for i in CONTROLS[config.variant]],
                 "init_mean": init_mean, "mean_init": mean_init, **spent,
                 "cpu_seconds": None if used is None else cpu_before + used, "cpu_seconds_from_episode": cpu_from,
                 "running_success": float(np.mean(recent)) if recent else None,
                 "command": command_of(config, fixed, every, init_mean), "commit": commit, "dgbench_version": __version__,
                 "benchmark_version": version}
            _write_log(rows, log_path)  # the log first: a checkpoint never counts episodes the log lacks
            _atomic_save(model, ckpt, m)
            if snapshot_due(saved[0], len(rows)):
                export_actor(ckpt, folder / "snapshots" / f"episode_{len(rows):07d}.zip")
                plot_curve(folder.parent)  # the curve as it stands, for a run that is watched or killed
            saved[0] = len(rows)

        class Recorder(BaseCallback):
            def _on_step(self) -> bool:
                counts[:] += 1
                for i in np.flatnonzero(self.locals["dones"]):
                    info = self.locals["infos"][i]
                    rows.append({"episode": len(rows), "outcome": str(info.get("outcome", "")),
                                 "success": bool(self.locals["rewards"][i] > 0), "steps": int(counts[i]),
                                 "wall_time": time.time() - t_start, "std": std_at(len(rows), every)})
                    counts[i] = 0
                    if on_episode is not None:
                        on_episode(rows[-1])
                return len(rows) < config.episodes and (config.max_steps is None or model.num_timesteps < config.max_steps)

            def _on_rollout_start(self) -> None:
                now = time.perf_counter()
                spent["update_seconds"] += now - clock["mark"]
                clock["mark"] = now

            def _on_rollout_end(self) -> None:
                now = time.perf_counter()
                spent["rollout_seconds"] += now - clock["mark"]
                clock["mark"] = now
                save()

        if len(rows) < config.episodes and (config.max_steps is None or steps0 < config.max_steps):
            model.learn(total_timesteps=10**12, callback=CallbackList([schedule, Recorder()]), reset_num_timesteps=False)
        save()
    finally:
        vec.close()
    plot_curve(folder.parent)
    success = np.asarray([r["success"] for r in rows[-RUNNING:]], np.float64)
    return TrainResult(folder, len(rows), int(model.num_timesteps), steps0 if meta is not None else 0,
                       float(success.mean()) if len(success) else float("nan"))


def seed_curves(variant_dir: Path) -> tuple[np.ndarray, np.ndarray, list[float], list[int]] | None:
    """A variant's running success over its seed folders, out to the longest log: at each episode the mean
    over the seeds that reached it and their std (NaN where fewer than two did), the longest log's std
    schedule (the same for every seed), and each seed's episode count; None if none has an episode.

    Not cut to the shortest log: a seed that has just started would hide the finished ones."""
    logs = [read_log(p) for p in sorted(Path(variant_dir).glob("seed_*/episodes.parquet"))]
    logs = [log for log in logs if log]
    if not logs:
        return None
    lengths = [len(log) for log in logs]
    stack = np.full((len(logs), max(lengths)), np.nan)
    for row, log in zip(stack, logs):
        row[: len(log)] = _running(np.asarray([r["success"] for r in log], np.float64))
    reached = np.isfinite(stack).sum(0)
    mean = np.nansum(stack, 0) / reached
    sd = np.sqrt(np.nansum((stack - mean) ** 2, 0) / reached)
    sd[reached < 2] = np.nan
    longest = logs[int(np.argmax(lengths))]
    return mean, sd, [r["std"] for r in longest], lengths


def seeds_text(lengths: list[int]) -> str:
    """'7,500' for one seed or seeds of equal length, '7,500 and 95' for seeds at different points."""
    if len(set(lengths)) == 1:
        return f"{lengths[0]:,}"
    return ", ".join(f"{n:,}" for n in lengths[:-1]) + f" and {lengths[-1]:,}"


def plot_curve(variant_dir: Path) -> Path | None:
    """``training_curve.png`` in `variant_dir`: the running success rate, mean and spread over seed folders."""
    curves = seed_curves(variant_dir)
    if curves is None:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mean, sd, stds, lengths = curves
    seeds = len(lengths)
    x = np.arange(1, len(mean) + 1)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(x, mean, label=f"mean of {seeds} seed(s)" + (f" ({seeds_text(lengths)} episodes)" if seeds > 1 else ""))
    if seeds > 1:
        ax.fill_between(x, mean - sd, mean + sd, alpha=0.3, label="±1 std over seeds")
    ax.set(xlabel="episode", ylabel=f"success rate (past {RUNNING:,} episodes)", ylim=(0, 1), title=variant_dir.name)
    if stds:
        twin = ax.twinx()
        twin.plot(x, stds, color="grey", lw=0.8, ls="--", label="policy std (schedule)")
        twin.set(ylabel="policy std", ylim=(0, 1.05))
        twin.legend(loc="upper right", fontsize=8)
    ax.legend(loc="lower right")
    fig.tight_layout()
    path = variant_dir / "training_curve.png"
    tmp = variant_dir / "training_curve.tmp.png"
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)
    return path
