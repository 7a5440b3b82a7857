"""The cost of running agents in their own process (issue "A leaderboard that cannot be cheated").

Two measurements, each as a ratio within one run (this machine is shared and noisy):

1. **Per decision**: one ``act()`` round trip (the current state out, the action back) and one
   tool call round trip (``tools.predict``), sandboxed, against the same calls in-process, on a
   stub observation and stub tools (nothing but the isolation is timed), with this process and
   the agent's on one core, as the runner places a sandboxed worker and its agent.
2. **Whole episodes**: the first N trials of a setup through the real runner (one worker), with
   ``agent_process`` "none" and "sandbox" alternated (timed from the first trial's result to the
   last's, so that start-up is left out) over ``--repeats`` rounds, for an agent that
   only acts (fixed) and one that calls tools every decision (online_ik); episodes/s per core,
   and the sandboxed run's throughput as a share of the in-process one (median over rounds).

    python benchmarks/sandbox_cost.py --trials 12 --repeats 2 --json results/bench/sandbox_cost.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import dgbench  # noqa: F401  first: it pins the numerics before numpy loads (dgbench/numerics.py)

HERE = Path(__file__).resolve().parent

AGENTS_FILE = HERE / "sandbox_cost_agents.py"


def per_decision(n: int) -> dict:
    from dgbench.api import EpisodeInfo, IterationState, NullTools, Observation
    from dgbench.isolation.host import AgentProcess
    from dgbench.plugins import prepare_agent

    class StubTools(NullTools):
        def now(self):
            return 0.0

        def predict(self, look_ahead):
            import numpy as np

            return np.zeros(7)

    import os

    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(before)})  # as the runner pins a sandboxed worker (and its agent) to one core
    state = IterationState.zeros()
    obs = Observation.from_history([state], StubTools())
    info = EpisodeInfo("blocks_3_6", 0, "mustard_bottle")
    out = {}
    for label, cls in (("act", "JustActs"), ("tool_call", "TenPredictions")):
        spec = prepare_agent(f"{AGENTS_FILE}:{cls}", {})
        inproc = spec.build()
        inproc.reset(info)
        t = time.perf_counter()
        for _ in range(n):
            inproc.act(obs)
        t_in = (time.perf_counter() - t) / n
        host = AgentProcess(spec)
        remote = host.episode()
        remote.reset(info)
        remote.act(obs)  # warm
        t = time.perf_counter()
        for _ in range(n):
            remote.act(obs)
        t_out = (time.perf_counter() - t) / n
        remote.finish()
        host.close()
        calls = 10 if label == "tool_call" else 0
        out[label] = {"in_process_us": t_in * 1e6, "sandboxed_us": t_out * 1e6,
                      "overhead_us": (t_out - t_in) * 1e6 / (calls or 1), "per": "tool call" if calls else "decision"}
    os.sched_setaffinity(0, before)
    return out


def episodes(agent: str, params: dict, trials: int, repeats: int) -> dict:
    from dgbench.plugins import prepare_agent
    from dgbench.runner import LocalPool, RunSpec

    spec = prepare_agent(agent, params)
    rounds, decisions = [], 0
    for _ in range(repeats):
        times = {}
        for mode in ("none", "sandbox"):
            # From the first trial's result to the last's: the workers' start-up is left out.
            outs, stamps = [], []
            for o in LocalPool(1).run(RunSpec("blocks_3_6", spec, agent_process=mode), list(range(trials + 1))):
                outs.append(o)
                stamps.append(time.perf_counter())
            times[mode] = stamps[-1] - stamps[0]
            decisions = sum(o.row.iterations for o in outs[1:])
        rounds.append(times)
    share = [r["none"] / r["sandbox"] for r in rounds]
    return {"agent": spec.label, "trials": trials, "decisions": decisions, "rounds": rounds,
            "episodes_per_s_none": trials / statistics.median(r["none"] for r in rounds),
            "episodes_per_s_sandbox": trials / statistics.median(r["sandbox"] for r in rounds),
            "sandbox_throughput_share": statistics.median(share)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--decisions", type=int, default=2000)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    report = {"command": "benchmarks/sandbox_cost.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "per_decision": per_decision(args.decisions), "episodes": []}
    for r in report["per_decision"].values():
        print(f"{r['per']}: in-process {r['in_process_us']:.1f} us, sandboxed {r['sandboxed_us']:.1f} us "
              f"({r['overhead_us']:.1f} us more per {r['per']})")
    for agent, params in (("fixed", {"look_ahead": 2, "time_budget": 1}), ("online_ik", {})):
        e = episodes(agent, params, args.trials, args.repeats)
        report["episodes"].append(e)
        print(f"{e['agent']}: {e['episodes_per_s_none']:.3f} episodes/s in-process, {e['episodes_per_s_sandbox']:.3f} "
              f"sandboxed ({e['decisions']} decisions): sandboxed throughput {e['sandbox_throughput_share']:.1%} of in-process")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
