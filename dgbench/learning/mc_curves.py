"""The meta-controller variants' training side by side (`dgbench train curves`): what each cost and how it learned.

Reads every ``mc_<variant>/seed_<S>/`` under a training folder (the layout `dgbench train mc`
writes) from its log and checkpoint record only, so it works on a run that is still going.
`summarize` gives one row per variant; `plot_curves` draws the running success rates of all
variants on one axis, above their std schedules, since the variants may run different
(compressed) schedules and a curve is read against its own.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .mc_record import PAPER_EPISODES, PAPER_STD_EVERY, VARIANTS
from .mc_train import RUNNING, read_meta, seed_curves, seeds_text

__all__ = ["PAPER_EPISODES", "plot_curves", "summarize", "variant_dirs"]
MIN_WINDOW = 50  # the running rate over fewer episodes is noise; the curves start after it


def variant_dirs(training_dir: str | os.PathLike) -> dict[str, Path]:
    """mc_<variant> folders that hold at least one seed with a log, in the paper's order (tl, t, l)."""
    root = Path(training_dir)
    return {v: root / f"mc_{v}" for v in VARIANTS if list((root / f"mc_{v}").glob("seed_*/episodes.parquet"))}


def summarize(training_dir: str | os.PathLike) -> list[dict]:
    """Per variant: seeds, episodes and steps (summed over seeds), the schedule, the running success at the
    end (mean over seeds; ``per_seed`` has each seed's episodes and final rate), the wall hours of rollouts and updates, and the core-hours counted by the records.

    ``core_hours`` covers each record from its ``cpu_seconds_from_episode`` on; ``core_hours_counted_from``
    is the largest such episode over the seeds (0: all of training was counted)."""
    rows = []
    for variant, folder in variant_dirs(training_dir).items():
        seeds = sorted(p.parent for p in folder.glob("seed_*/episodes.parquet") if (p.parent / "checkpoint.zip").exists())
        metas = [read_meta(s / "checkpoint.zip") for s in seeds]
        if not metas:
            continue
        finals = [m["running_success"] for m in metas if m.get("running_success") is not None]
        every = sorted({int(m.get("std_every", PAPER_STD_EVERY)) for m in metas})
        rows.append({
            "agent": f"mc_{variant}", "seeds": len(metas),
            "episodes": sum(int(m["episodes"]) for m in metas), "steps": sum(int(m["steps"]) for m in metas),
            "std_every": every[0] if len(every) == 1 else every,
            "compression": PAPER_STD_EVERY / every[0] if len(every) == 1 else None,
            "fixed": metas[0].get("fixed", {}),
            "running_success": float(np.mean(finals)) if finals else None,
            "per_seed": [(s.name, int(m["episodes"]), m.get("running_success")) for s, m in zip(seeds, metas)],
            "wall_hours": sum(m.get("rollout_seconds", 0.0) + m.get("update_seconds", 0.0) for m in metas) / 3600,
            "core_hours": sum(m.get("cpu_seconds") or 0.0 for m in metas) / 3600,
            "core_hours_counted_from": max(int(m.get("cpu_seconds_from_episode", 0)) for m in metas),
        })
    return rows


def plot_curves(training_dir: str | os.PathLike, out: str | os.PathLike) -> Path | None:
    """One figure: every variant's running success rate (mean over seeds, band ±1 std if several) over
    episodes, and below it each variant's action-std schedule. None if no variant has a log."""
    dirs = variant_dirs(training_dir)
    if not dirs:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    setups = set()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 5), sharex=True, gridspec_kw={"height_ratios": (3, 1)})
    for variant, folder in dirs.items():
        curves = seed_curves(folder)
        if curves is None:
            continue
        mean, sd, stds, lengths = curves
        seeds = len(lengths)
        setups.update(read_meta(c)["setup"] for c in folder.glob("seed_*/checkpoint.zip"))
        x = np.arange(1, len(mean) + 1)
        shown = x > MIN_WINDOW
        line, = top.plot(x[shown], mean[shown], lw=1.2,
                         label=f"mc_{variant} ({seeds} seed{'s' if seeds > 1 else ''}, {seeds_text(lengths)} episodes)")
        if seeds > 1:
            top.fill_between(x[shown], (mean - sd)[shown], (mean + sd)[shown], color=line.get_color(), alpha=0.25)
        bottom.plot(x, stds, color=line.get_color(), lw=1)
    top.set(ylabel=f"success (past {RUNNING:,} episodes)", ylim=(0, 1), title="meta-controller training on " + ", ".join(sorted(setups)))
    top.legend(loc="lower right", fontsize=8)
    top.grid(alpha=0.3)
    bottom.set(xlabel="episode", ylabel="policy std", ylim=(0, 1.05))
    bottom.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.stem + ".tmp" + out.suffix)
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, out)
    return out
