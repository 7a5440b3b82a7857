"""Learned components: train predictor, train mc, train export-mc, eval predictor."""

from __future__ import annotations

from pathlib import Path

import click
from rich.table import Table

from .app import _fail, console, main
from .progress import progress_bar


@main.group()
def train() -> None:
    """Trains the learned components (the object pose predictor)."""


@train.command("predictor")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the initialisation, batch order and noise.")
@click.option("--epochs", type=click.IntRange(min=1), default=None, help="Epochs (default: the shipped weights' count).")
@click.option("--trajectories", type=click.IntRange(min=1), default=None,
              help="Training trajectories per trajectory type (default: the shipped weights' count).")
@click.option("--out", "out", type=click.Path(path_type=Path), default=Path("build/predictor/predictor_mlp.npz"), show_default=True,
              help="Weights file; a JSON record is written beside it. Ship with --out dgbench/data/predictor_mlp.npz.")
@click.option("--checkpoints", type=click.Path(path_type=Path), default=Path("build/predictor/checkpoints"), show_default=True,
              help="Checkpoint folder (ignored by git).")
@click.option("--resume", is_flag=True, help="Continue from the checkpoint of an interrupted run with the same options.")
def train_predictor(seed, epochs, trajectories, out, checkpoints, resume) -> None:
    """Trains the MLP pose predictor on trajectories from the training seed space."""
    from dataclasses import replace

    from ..learning.predictor_train import CheckpointError, TrainConfig, export
    from ..learning.predictor_train import train as run_training

    base = TrainConfig()
    config = replace(base, seed=seed, epochs=epochs or base.epochs,
                     train=replace(base.train, trajectories_per_kind=trajectories or base.train.trajectories_per_kind))
    command = (f"dgbench train predictor --seed {seed} --epochs {config.epochs} "
               f"--trajectories {config.train.trajectories_per_kind} --out {out}")
    console.print(f"[bold]pose predictor[/]: {config.train.n_histories:,} training histories x {config.train.horizons_per_history} horizons, "
                  f"{config.epochs} epochs, seed {seed}, checkpoints in {checkpoints}")
    with progress_bar(width=10) as bar:
        data_task = bar.add_task("data", total=None, info="")
        step_task = bar.add_task("training", total=None, info="")

        def on_data(done, total):
            bar.update(data_task, completed=done, total=total)

        def on_step(step, total, loss):
            if step % 20 == 0 or step == total:
                bar.update(step_task, completed=step, total=total, info=f"loss {loss:.2f}")

        def on_epoch(r):
            bar.console.print(f"epoch {r.epoch:3d}: train loss {r.train_loss:.3f}, val position error {r.val_position_cm:.3f} cm, "
                              f"val yaw error {r.val_yaw_rad:.4f} rad ({r.seconds:.0f} s)")

        try:
            result = run_training(config, checkpoints, resume, on_data, on_step, on_epoch)
        except CheckpointError as e:
            _fail(str(e))
        except KeyboardInterrupt:
            _fail(f"interrupted: the last finished epoch is in {checkpoints}; add --resume to carry on", 130)
    weights, record = export(result, out, command)
    console.print(f"wrote [bold]{weights}[/] and {record} in {result.wall_seconds:.0f} s")



@train.command("mc")
@click.option("--variant", required=True, type=click.Choice(["t", "l", "tl"]),
              help="tl: MC(T+L), both; t: MC(T), time budget only; l: MC(L), look-ahead only.")
@click.option("--episodes", required=True, type=click.IntRange(min=1), help="Finished episodes to reach (counting a resumed run's).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True, help="Environment worker processes.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", "out", type=click.Path(path_type=Path), default=None,
              help="Run folder (default: results/training/mc_<variant>/seed_<S>/); resumes from its checkpoint.")
@click.option("--fixed-look-ahead", type=float, default=None, help="MC(T)'s fixed T_L, s (default: the grid search's tuned pair).")
@click.option("--fixed-time-budget", type=float, default=None, help="MC(L)'s fixed T_T, s (default: the grid search's tuned pair).")
@click.option("--n-steps", type=click.IntRange(min=2), default=None, help="PPO steps per worker per rollout (default 512).")
@click.option("--max-steps", type=click.IntRange(min=1), default=None, help="Also stop at this many environment steps in all.")
@click.option("--std-every", type=click.IntRange(min=1), default=None,
              help="Episodes per 0.05 step of the action std (default: the paper's 5,000; a resumed run keeps its own).")
@click.option("--init-mean", type=click.Choice(["tuned", "centre"]), default=None,
              help="Where the policy's action means start: the grid search's tuned pair (the default for a new run) "
                   "or the centre of the action box (a resumed run keeps its own).")
@click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="Where the environment workers run: processes here, or Ray actors (pip install 'dgbench[ray]').")
@click.option("--address", default=None, help="The Ray cluster to join (default: a new local Ray instance).")
def train_mc(variant, episodes, workers, seed, out, fixed_look_ahead, fixed_time_budget, n_steps, max_steps, std_every,
             init_mean, executor, address) -> None:
    """Trains the PPO meta-controller (paper: LSTM actor and critic, scheduled std, gamma 0.95)."""
    from ..learning.mc_train import TrainConfig, TrainingError
    from ..learning.mc_train import train as run_training

    fixed = {k: v for k, v in (("look_ahead", fixed_look_ahead), ("time_budget", fixed_time_budget)) if v is not None}
    try:
        config = TrainConfig(variant, episodes, workers, seed, out, fixed, n_steps=n_steps,
                             batch_size=min(64, n_steps * workers) if n_steps else None, max_steps=max_steps,
                             std_every=std_every, init_mean=init_mean, executor=executor, address=address)
        console.print(f"[bold]mc_{variant}[/] seed {seed}: {episodes:,} episodes, {workers} worker(s) -> {config.folder}")
        result = run_training(config, lambda r: console.print(
            f"episode {r['episode']:6d}: {r['outcome']:<18} {r['steps']:4d} steps, std {r['std']:.2f}") if r["episode"] % 10 == 0 else None)
    except TrainingError as e:
        _fail(str(e))
    except RuntimeError as e:  # RayUnavailable: no Ray, or no cluster at --address
        if type(e).__name__ != "RayUnavailable":
            raise
        _fail(str(e))
    resumed = f", resumed from step {result.resumed_from:,}" if result.resumed_from else ""
    rate = (f"success over the last {min(result.episodes, 1000):,}: {result.success_rate:.1%}" if result.episodes
            else "no episode finished yet")
    console.print(f"{result.episodes:,} episodes, {result.steps:,} steps{resumed}; {rate}. "
                  f"Checkpoint, log and curve in {result.folder}")

@train.command("export-mc")
@click.option("--checkpoint", required=True, type=click.Path(path_type=Path, exists=True, dir_okay=False),
              help="A checkpoint.zip or snapshot of `dgbench train mc`.")
@click.option("--out", "out", type=click.Path(path_type=Path), default=None,
              help="Default: the package's dgbench/data/mc/<variant>.zip, which the mc agents load.")
def train_export_mc(checkpoint, out) -> None:
    """Ships a trained meta-controller: a slim copy (weights and record, no optimizer state)."""
    from ..learning.mc_train import TrainingError, export_actor, read_meta, training_benchmark_version

    try:
        meta = read_meta(checkpoint)
    except (TrainingError, OSError, ValueError) as e:
        _fail(str(e))
    out = out or Path(__file__).resolve().parents[1] / "data" / "mc" / f"{meta['variant']}.zip"
    note = {"exported_from": _relative(checkpoint)}
    if "benchmark_version" not in meta:  # a record from before the field: the version its setup has now
        note["benchmark_version"] = training_benchmark_version(meta["setup"])
        note["benchmark_version_from"] = "export"
    path = export_actor(checkpoint, out, note)
    console.print(f"wrote [bold]{path}[/] ({path.stat().st_size / 1e3:.0f} kB): mc_{meta['variant']} after "
                  f"{meta['episodes']:,} episodes, {meta['steps']:,} steps")


@train.command("curves")
@click.option("--training", "training_dir", type=click.Path(path_type=Path, file_okay=False), default=Path("results/training"),
              show_default=True, help="The folder of mc_<variant>/seed_<S>/ runs.")
@click.option("--figure", type=click.Path(path_type=Path), default=Path("docs/training_curves.png"), show_default=True)
def train_curves(training_dir, figure) -> None:
    """The meta-controller variants' training side by side: a table of their cost and one figure of their curves."""
    from ..learning.mc_curves import PAPER_EPISODES, plot_curves, summarize

    if not training_dir.is_dir():
        _fail(f"{training_dir}: no such folder; train with `dgbench train mc` first")
    rows = summarize(training_dir)
    if not rows:
        _fail(f"{training_dir}: no mc_<variant>/seed_<S>/ run with a log and checkpoint")
    table = Table(title=f"training under {training_dir}")
    for col in ("agent", "seeds", "episodes", "steps", "std every", "fixed", "success (last 1,000)", "wall h", "core h"):
        table.add_column(col, justify="left" if col in ("agent", "fixed") else "right")
    for r in rows:
        core = f"{r['core_hours']:.2f}" + (f" (from ep. {r['core_hours_counted_from']:,})" if r["core_hours_counted_from"] else "")
        every = r["std_every"] if isinstance(r["std_every"], list) else f"{r['std_every']:,} ({r['compression']:g}x compressed)"
        episodes, success = f"{r['episodes']:,}", f"{r['running_success']:.3f}" if r["running_success"] is not None else "-"
        if r["seeds"] > 1:  # seeds may stand at different points: each one's count and rate
            episodes += " (" + " + ".join(f"{n:,}" for _, n, _ in r["per_seed"]) + ")"
            success += " (" + ", ".join("-" if s is None else f"{s:.3f}" for _, _, s in r["per_seed"]) + ")"
        table.add_row(r["agent"], str(r["seeds"]), episodes, f"{r['steps']:,}", str(every),
                      ", ".join(f"{k} {v:g} s" for k, v in r["fixed"].items()) or "-", success,
                      f"{r['wall_hours']:.2f}", core)
    console.print(table)
    console.print(f"the paper's schedule: std from 1 down by 0.05 every 5,000 episodes, {PAPER_EPISODES:,} episodes a seed")
    path = plot_curves(training_dir, figure)
    console.print(f"wrote [bold]{path}[/]")


@main.group("eval")
def eval_group() -> None:
    """Evaluates the learned components against their baselines."""


@eval_group.command("predictor")
@click.option("--weights", type=click.Path(path_type=Path), default=None, help="Weights file (default: the shipped ones).")
@click.option("--cases", type=click.IntRange(min=1), default=500, show_default=True, help="Evaluation cases per trajectory type.")
@click.option("--seed", type=int, default=0, show_default=True, help="Evaluation seed (eval seed space).")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("results/predictor"), show_default=True)
@click.option("--plot", "plot_path", type=click.Path(path_type=Path), default=Path("docs/predictor_error.png"), show_default=True)
def eval_predictor(weights, cases, seed, out_dir, plot_path) -> None:
    """Position error vs look-ahead per trajectory type (MLP, constant velocity, Kalman), plot, timings."""
    from ..learning.predictor_eval import TABLE_LOOK_AHEADS, evaluate, write
    from ..pipeline.learned_predictor import MLPWeights, WeightsError, shipped_weights_path

    path = weights or shipped_weights_path()
    try:
        w = MLPWeights.load(path)
    except WeightsError as e:
        _fail(str(e))
    with console.status(f"evaluating on {cases} cases per trajectory type ..."):
        report = evaluate(w, cases, seed)
    command = f"dgbench eval predictor --cases {cases} --seed {seed} --out {out_dir} --plot {plot_path}" + (f" --weights {weights}" if weights else "")
    import hashlib

    shown = str(weights) if weights else f"shipped (dgbench/data/{path.name})"
    paths = write(report, out_dir, plot_path, {"weights": shown, "weights_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                                              "command": command})
    rows = {(r.predictor, r.kind, r.look_ahead): r for r in report.rows}
    names = ("mlp", "constant_velocity", "kalman")
    for kind in dict.fromkeys(r.kind for r in report.rows):
        table = Table(title=f"{kind}: position error (cm), mean and 90th percentile")
        table.add_column("look-ahead", justify="right")
        for name, short in zip(names, ("MLP", "const. vel.", "Kalman")):
            table.add_column(f"{short} mean", justify="right")
            table.add_column("p90", justify="right", style="dim")
        for la in TABLE_LOOK_AHEADS:
            cells = [f"{v:.1f}" for name in names for v in (rows[(name, kind, la)].mean_mm / 10, rows[(name, kind, la)].p90_mm / 10)]
            table.add_row(f"{la:.0f} s", *cells)
        console.print(table)
    timing = Table(title="inference time per call (µs)")
    for col in ("predictor", "1 look-ahead", "81 look-aheads (0-8 s)"):
        timing.add_column(col, justify="left" if col == "predictor" else "right")
    for t in report.timings:
        timing.add_row(t.predictor, f"{t.per_call_us:.0f}", f"{t.full_range_us:.0f}")
    console.print(timing)
    verdict = "[green]met[/]" if report.goal["all_met"] else "[red]not met[/]"
    console.print(f"goal (MLP below constant velocity at every look-ahead >= 2 s; no worse on linear): {verdict}  "
                  + ", ".join(f"{k} worst MLP/CV {v['worst_ratio_mlp_over_cv']:.2f}" for k, v in report.goal.items() if k != "all_met"))
    console.print("wrote " + ", ".join(str(p) for p in paths) + f" ({report.seconds:.0f} s)")


def _relative(path: Path) -> str:
    """`path` relative to the current folder where it lies below it (a record names no machine's folders)."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)
