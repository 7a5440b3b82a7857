"""The leaderboard as a figure: success rate (95 % interval) and grasping time per setup and agent.

Drawn from the scores table alone (like everything in scoring, no simulator), with the paper's
numbers as hollow markers where the paper has the agent: a reference from the authors' own
simulator, not a target.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

from .score import PAPER_NAMES, SETUP_TITLES, _agents_in_order, _setups_in_order


def draw_leaderboard(scores: pa.Table, path: str | Path, paper_table: dict | None = None) -> Path:
    """PNG at `path`: one column per setup, success rate on top, grasping time below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = scores.to_pylist()
    if not rows:
        raise ValueError("no scores to draw")
    cells = {(r["setup"], r["agent"]): r for r in rows}
    setups = [s for s in _setups_in_order(r["setup"] for r in rows) if any(k[0] == s for k in cells)]
    agents = _agents_in_order(r["agent"] for r in rows)[::-1]  # first agent on top
    paper = {(r["setup"], r["agent"]): r for r in (paper_table or {}).get("rows", [])}
    height = 1.2 + 0.38 * len(agents)
    fig, axes = plt.subplots(2, len(setups), figsize=(3.4 * len(setups) + 1.6, 2 * height), dpi=110,
                             sharey=True, squeeze=False)
    ys = range(len(agents))
    for col, setup in enumerate(setups):
        top, bottom = axes[0][col], axes[1][col]
        for y, agent in zip(ys, agents):
            r = cells.get((setup, agent))
            ref = paper.get((setup, agent))
            if r is not None and r["success_rate"] is not None:  # a run with no trial yet has no rate
                colour = "tab:blue" if r["complete"] else "tab:grey"
                top.barh(y, r["success_rate"], color=colour, alpha=0.8, height=0.7)
                top.errorbar(r["success_rate"], y, xerr=[[r["success_rate"] - r["ci_low"]], [r["ci_high"] - r["success_rate"]]],
                             fmt="none", ecolor="k", elinewidth=0.9, capsize=2)
                top.text(0.99, y, f"n={r['n_trials']}", ha="right", va="center", fontsize=6, color="dimgrey",
                         transform=top.get_yaxis_transform())
                if r["grasp_time_mean"] is not None:
                    bottom.barh(y, r["grasp_time_mean"], color=colour, alpha=0.8, height=0.7)
                    if r["grasp_time_std"] is not None:
                        bottom.errorbar(r["grasp_time_mean"], y, xerr=r["grasp_time_std"], fmt="none", ecolor="k",
                                        elinewidth=0.9, capsize=2)
            if ref is not None:
                top.plot(ref["success_rate"], y, marker="D", mfc="none", mec="tab:red", ms=5, linestyle="none")
                bottom.plot(ref["grasp_time_mean_s"], y, marker="D", mfc="none", mec="tab:red", ms=5, linestyle="none")
        top.set_xlim(0.0, 1.0)
        top.set_title(SETUP_TITLES.get(setup, setup), fontsize=9)
        top.set_xlabel("success rate (95% interval)", fontsize=8)
        bottom.set_xlabel("grasping time (s), successes: mean ± sd", fontsize=8)
        bottom.set_xlim(left=0.0)
        for ax in (top, bottom):
            ax.grid(axis="x", alpha=0.3)
            ax.tick_params(labelsize=7)
    labels = [PAPER_NAMES.get(a, a) for a in agents]
    for ax in (axes[0][0], axes[1][0]):
        ax.set_yticks(list(ys), labels)
    handles = [plt.Rectangle((0, 0), 1, 1, color="tab:blue", alpha=0.8),
               plt.Rectangle((0, 0), 1, 1, color="tab:grey", alpha=0.8)]
    names = ["dgbench", "dgbench, run incomplete"]
    if paper:
        handles.append(plt.Line2D([], [], marker="D", mfc="none", mec="tab:red", linestyle="none"))
        names.append("paper, their simulator (reference only)")
    fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=8, frameon=False)
    versions = sorted({r["benchmark_version"] or "unknown" for r in rows})
    fig.text(0.01, 0.005, versions[0] if len(versions) == 1 else "benchmark version per setup: see LEADERBOARD.md",
             fontsize=6, color="grey")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
