"""Small consolidated runs written through ResultStore, for the tests of the parquet-only tools."""

from __future__ import annotations

import math

from dgbench.results.store import IterationRow, ResultStore, RunMeta, TrialRow


def _trial(tid, agent, grasp=5.0, setup="blocks_3_6"):
    return TrialRow(
        setup=setup, trial_id=tid, agent=agent, benchmark_version="v1", clock="virtual", outcome="success",
        success=True, grasp_time=grasp, episode_time=30.0, iterations=2, t_agent=0.0, t_prediction=0.0, t_ik=0.25,
        t_grasp_planning=0.0, t_motion_planning=0.0, collision_checks=0, clipped_actions=0, error=None, seed=tid,
    )


def _iteration(tid, i, agent, distance=0.1, setup="blocks_3_6"):
    return IterationRow(
        setup=setup, trial_id=tid, agent=agent, iteration=i, sim_time=0.5 * i, look_ahead=1.0, time_budget=0.5,
        look_ahead_raw=1.0, time_budget_raw=0.5, grasp_index=3, grasp_ok=True, plan_success=True, plan_time=0.01,
        plan_checks=10, ee_target_distance=distance, predicted_distance=math.nan, charged=0.02,
    )


def write_run(root, agent, ids, numerics="n1", setup="blocks_3_6", **changes):
    """A consolidated run of trials `ids`; changes: {trial id: (grasp time, iteration-1 distance)}."""
    store = ResultStore(root, setup, agent, RunMeta(setup=setup, agent=agent, benchmark_version="v1",
                                                             clock="virtual", agent_spec=agent, n_trials=len(ids), numerics=numerics))
    store.write_meta()
    trials, iters = [], []
    for t in ids:
        grasp, distance = changes.get(f"t{t}", (5.0, 0.1))
        trials.append(_trial(t, agent, grasp, setup))
        iters += [_iteration(t, 0, agent, setup=setup), _iteration(t, 1, agent, distance, setup)]
    store.append(trials, iters)
    store.consolidate()
    return root / setup / f"{agent}.parquet"
