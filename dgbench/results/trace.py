"""One trial's iterations as a figure: what the agent chose, and what it led to.

The paper shows a meta-controller's episode as the look-ahead and time budget it assigned at
each iteration (Fig. "Meta-controller demonstration", (c) and (d)); this draws the same from
the iteration table, for one or several runs of the same trial side by side, with the
planner's outcome and the distances that explain them. Reads only parquet.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq

from .store import ITERATION_SCHEMA, TRIAL_SCHEMA, ResultsError, conform, iterations_path_for, one_run_file, read_table


@dataclass(frozen=True)
class Trace:
    """One run's trial: its trial row and its iteration rows in order."""

    run: Path
    trial: dict
    iterations: list[dict]

    @property
    def label(self) -> str:
        return f"{short_agent(self.trial['agent'])} ({self.run.parent.name})"


def short_agent(agent: str) -> str:
    """An agent label for a legend: a file path in a parameter (escaped %2F in the label, e.g.
    mc_tl_checkpoint=results%2Ftraining%2F...%2Fepisode_0005000.zip) shortened to its file name."""
    from urllib.parse import unquote

    return re.sub(r"=([^_=]*%2F[^=]*?)(?=_[A-Za-z]+=|$)", lambda m: "=" + Path(unquote(m.group(1))).name, agent)


class IterationsNotStored(ResultsError):
    """The run keeps no iteration rows for this trial (``--iterations sample|none``): rerun it."""


def load_trace(run: str | Path, trial_id: int) -> Trace:
    """Trial `trial_id` of the run file `run`, with its iterations, or a ResultsError that says why not
    (IterationsNotStored where the run did not keep them)."""
    run = one_run_file(run)
    rows = [r for r in read_table(run, TRIAL_SCHEMA).to_pylist() if r["trial_id"] == trial_id]
    if not rows:
        raise ResultsError(f"{run}: has no trial {trial_id}")
    it_path = iterations_path_for(run)
    if not it_path.exists():
        raise IterationsNotStored(f"{run}: no iteration table beside it ({it_path.name})")
    try:  # read only this trial's rows: a random agent's table holds hundreds of thousands
        table = pq.read_table(it_path, filters=[("trial_id", "=", trial_id)])
    except Exception as e:  # pyarrow raises several types for a damaged file
        raise ResultsError(f"{it_path}: cannot read parquet: {e}") from e
    iterations = sorted(conform(table, ITERATION_SCHEMA, it_path).to_pylist(), key=lambda r: r["iteration"])
    if not iterations and rows[0]["iterations"]:
        raise IterationsNotStored(f"{it_path}: holds no iteration rows of trial {trial_id}")
    if len(iterations) != rows[0]["iterations"]:
        raise ResultsError(f"{it_path}: trial {trial_id} has {len(iterations)} iteration rows, its trial row says "
                           f"{rows[0]['iterations']}")
    return Trace(run, rows[0], iterations)


def _ending(trial: dict) -> tuple[float, str]:
    if trial["success"]:
        return trial["grasp_time"], f"grasped at {trial['grasp_time']:.2f} s"
    return trial["episode_time"], f"{trial['outcome']} at {trial['episode_time']:.2f} s"


def draw_trace(traces: list[Trace], path: str | Path) -> Path:
    """PNG at `path`: per run, by simulated time, the look-ahead, the time budget with each
    plan's time and outcome, and the end effector's and prediction's distances to the target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not traces:
        raise ValueError("no trace to draw")
    setups = {t.trial["setup"] for t in traces}
    ids = {t.trial["trial_id"] for t in traces}
    if len(setups) != 1 or len(ids) != 1:
        raise ValueError(f"the traces are of different trials ({sorted(setups)}, {sorted(ids)}): draw one trial")
    fig, (la, tb, dist) = plt.subplots(3, 1, figsize=(10, 7.5), dpi=110, sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, t in enumerate(traces):
        c = colours[k % len(colours)]
        rows = t.iterations
        end, how = _ending(t.trial)
        x = [r["sim_time"] for r in rows] + [end]
        label = f"{t.label}: {len(rows)} iterations, {how}"
        for ax in (la, tb, dist):
            ax.axvline(end, color=c, linestyle=":", linewidth=1)
        if not rows:  # an agent that failed before its first decision
            la.plot([], [], color=c, label=label)
            continue
        la.step(x, [r["look_ahead"] for r in rows] + [rows[-1]["look_ahead"]], where="post", color=c, label=label)
        clipped = [r for r in rows if not (r["look_ahead_raw"] == r["look_ahead"])]
        if clipped:
            la.plot([r["sim_time"] for r in clipped], [r["look_ahead"] for r in clipped], "x", color=c, ms=4,
                    label=f"{len(clipped)} clipped or NaN")
        tb.step(x, [r["time_budget"] for r in rows] + [rows[-1]["time_budget"]], where="post", color=c, alpha=0.7)
        for ok, marker in ((True, "o"), (False, "x")):
            pick = [r for r in rows if r["grasp_ok"] and r["plan_success"] == ok]
            if pick:
                tb.plot([r["sim_time"] for r in pick], [r["plan_time"] for r in pick], marker, color=c, ms=3,
                        mfc=c if ok else "none", linestyle="none",
                        label=f"{t.label}: plan {'found' if ok else 'failed'} ({len(pick)})")
        dist.plot([r["sim_time"] for r in rows], [r["ee_target_distance"] for r in rows], color=c, label=f"{t.label}: to the target")
        pd = [(r["sim_time"], r["predicted_distance"]) for r in rows if not math.isnan(r["predicted_distance"])]
        if pd:
            dist.plot(*zip(*pd), color=c, linestyle="--", alpha=0.7, label=f"{t.label}: to the predicted pose")
    la.set_ylabel("look-ahead T_L (s)")
    tb.set_ylabel("time budget T_T (s)\nmarkers: planning time")
    dist.set_ylabel("end effector's distance (m)")
    dist.set_xlabel("simulated time (s); dotted: the trial's end")
    for ax in (la, tb, dist):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    la.set_ylim(bottom=0.0)
    tb.set_ylim(bottom=0.0)
    dist.set_ylim(bottom=0.0)
    t0 = traces[0].trial
    fig.suptitle(f"{t0['setup']}, trial {t0['trial_id']} (seed {t0['seed']})", fontsize=10)
    fig.text(0.01, 0.005, t0["benchmark_version"], fontsize=6, color="grey")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
