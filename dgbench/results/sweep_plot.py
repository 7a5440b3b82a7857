"""The sweeps' figures (:mod:`dgbench.sweeps`), drawn from their score tables only."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from .score import PAPER_NAMES, SETUP_TITLES, Z95

_COLOURS = {"random": "#7f7f7f", "grid_search": "#1f77b4", "bo": "#ff7f0e", "online_ik": "#2ca02c",
            "online_reachability": "#9467bd", "mc_t": "#17becf", "mc_l": "#e377c2", "mc_tl": "#d62728"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, version: str, out_png: str | Path, rect=(0, 0, 1, 1)) -> Path:
    """The figure with its benchmark version in a corner, laid out within `rect`, written as a PNG (folders made)."""
    import matplotlib.pyplot as plt

    fig.text(0.01, 0.005, version, fontsize=6, color="grey")
    fig.tight_layout(rect=rect)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def _name(agent: str) -> str:
    return PAPER_NAMES.get(agent, agent)


def _errors(rows: list[dict]) -> np.ndarray:
    rate = np.array([r["success_rate"] for r in rows])
    return np.vstack([rate - np.array([r["ci_low"] for r in rows]), np.array([r["ci_high"] for r in rows]) - rate])


def _time_errors(rows: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Mean grasping time and the half-width of its 95 % normal interval (std / sqrt(successes))."""
    mean = np.array([np.nan if r["grasp_time_mean"] is None else r["grasp_time_mean"] for r in rows])
    half = np.array([np.nan if r["grasp_time_std"] is None or not r["n_success"] else
                     Z95 * r["grasp_time_std"] / np.sqrt(r["n_success"]) for r in rows])
    return mean, half


def draw_obstacles(scores: pa.Table, out_png: str | Path, training: tuple[int, int] = (3, 6)) -> Path:
    """Success rate (95 % Wilson intervals) against the number of obstacles, one line per agent."""
    plt = _plt()
    rows = [r for r in scores.to_pylist() if r["setup"].startswith("blocks_") and r["setup"][7:].isdigit()]
    if not rows:
        raise ValueError("no run of a blocks_<n> setup to draw")
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    ax.axvspan(training[0] - 0.5, training[1] + 0.5, color="0.93", zorder=0)
    ax.text((training[0] + training[1]) / 2, 0.02, "training range\n(3-6 Random Blocks)", ha="center", fontsize=7, color="0.4")
    agents = sorted({r["agent"] for r in rows}, key=lambda a: list(_COLOURS).index(a) if a in _COLOURS else 99)
    for k, agent in enumerate(agents):
        mine = sorted((r for r in rows if r["agent"] == agent), key=lambda r: int(r["setup"][7:]))
        x = np.array([int(r["setup"][7:]) for r in mine]) + (k - (len(agents) - 1) / 2) * 0.08
        n = sorted({r["n_trials"] for r in mine})
        ax.errorbar(x, [r["success_rate"] for r in mine], yerr=_errors(mine), marker="o", ms=4, capsize=2,
                    color=_COLOURS.get(agent), label=f"{_name(agent)} ({'/'.join(map(str, n))} trials)")
    ax.set_xticks(range(10))
    ax.set_xlabel("number of obstacles (blocks_<n>)")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title("Success rate with the number of obstacles (95 % Wilson intervals)", fontsize=10)
    return _save(fig, rows[0]["benchmark_version"], out_png)


def draw_param_sweep(scores: pa.Table, setup: str, centre: tuple[float, float], out_png: str | Path,
                     others: pa.Table | None = None) -> Path:
    """The paper's Fig. 5: success rate (top) and grasping time (bottom) against T_T at the centre's T_L (left) and
    against T_L at its T_T (right), the centre marked; `others` (score rows of other agents on
    the setup, e.g. the meta-controllers, scored on the points' trials) as horizontal lines."""
    plt = _plt()
    la, tb = centre
    rows = [r for r in scores.to_pylist() if r["setup"] == setup and r["look_ahead"] is not None]
    sweeps = [("time_budget", "time budget T_T (s)", [r for r in rows if r["look_ahead"] == la], f"T_L = {la:g} s"),
              ("look_ahead", "look-ahead T_L (s)", [r for r in rows if r["time_budget"] == tb], f"T_T = {tb:g} s")]
    if not any(s[2] for s in sweeps):
        raise ValueError(f"no fixed run on {setup} at T_L = {la:g} s or T_T = {tb:g} s to draw")
    extra = [r for r in (others.to_pylist() if others is not None else []) if r["setup"] == setup]
    fig, axes = plt.subplots(2, 2, figsize=(9.0, 6.2), dpi=110, sharex="col")
    for col, (key, xlabel, pts, fixed) in enumerate(sweeps):
        pts = sorted(pts, key=lambda r: r[key])
        x = np.array([r[key] for r in pts])
        top, bottom = axes[0, col], axes[1, col]
        if pts:
            top.errorbar(x, [r["success_rate"] for r in pts], yerr=_errors(pts), marker="o", ms=4, capsize=2,
                         color=_COLOURS["grid_search"], label=f"fixed, {fixed}")
            mean, half = _time_errors(pts)
            bottom.errorbar(x, mean, yerr=half, marker="o", ms=4, capsize=2, color=_COLOURS["grid_search"])
            at = [i for i, r in enumerate(pts) if (r["look_ahead"], r["time_budget"]) == (la, tb)]
            for i in at:  # the tuned pair
                top.plot(x[i], pts[i]["success_rate"], "s", ms=9, mfc="none", mec="red", mew=1.5,
                          label=f"swept around ({la:g} s, {tb:g} s)")
                bottom.plot(x[i], mean[i], "s", ms=9, mfc="none", mec="red", mew=1.5)
        for r in extra:
            colour = _COLOURS.get(r["agent"], "black")
            top.axhline(r["success_rate"], color=colour, ls="--", lw=1, label=_name(r["agent"]))
            if r["grasp_time_mean"] is not None:
                bottom.axhline(r["grasp_time_mean"], color=colour, ls="--", lw=1)
        if key == "time_budget":
            for ax in (top, bottom):
                ax.set_xscale("log")
                ax.set_xticks(x, [f"{v:g}" for v in x])
                ax.minorticks_off()
        top.set_ylim(0, 1)
        top.set_ylabel("success rate")
        bottom.set_ylabel("grasping time (s)")
        bottom.set_xlabel(xlabel)
        top.set_title(f"varying {'T_T' if key == 'time_budget' else 'T_L'}, {fixed}", fontsize=9)
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
    # One legend for all four panels, below them: inside, it hid points.
    handles, labels = {}, {}
    for ax in axes[0]:
        for h, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, h)
    labels = list(handles)
    fig.legend([handles[k] for k in labels], labels, loc="lower center", ncol=min(len(labels), 4), fontsize=7,
               frameon=False, bbox_to_anchor=(0.5, 0.0))
    n = sorted({r["n_trials"] for r in rows})
    fig.suptitle(f"{SETUP_TITLES.get(setup, setup)}: fixed meta-parameters around the tuned pair\n"
                 f"{'/'.join(map(str, n))} trials per point{'; dashed: other agents on the same trials' if extra else ''}; "
                 "95 % intervals; grasping time over successes", fontsize=9)
    rect = (0, 0.03 + 0.03 * ((len(labels) + 3) // 4), 1, 1)  # room for the legend's rows
    return _save(fig, rows[0]["benchmark_version"] if rows else "", out_png, rect)
