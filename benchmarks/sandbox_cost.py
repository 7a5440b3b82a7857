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
    python benchmarks/sandbox_cost.py --agents grid_search --trials 200 --block 50 --repeats 1 --json results/bench/sandbox_cost_v2.json
    python benchmarks/sandbox_cost.py --agents "" --startups 8 --decisions 200 --json results/bench/sandbox_startup.json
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


def startups(n: int) -> dict:
    """What a sandboxed `dgbench run` pays once before its trials (`runner.probe_sandbox`) and each
    worker once: an agent process of ``fixed`` started (container, cgroup, loopback down, the agent
    built) and closed, wall seconds, median of ``n``."""
    from dgbench.isolation.host import AgentProcess
    from dgbench.plugins import prepare_agent

    spec = prepare_agent("fixed", {"look_ahead": 2, "time_budget": 1})
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        AgentProcess(spec).close()
        times.append(time.perf_counter() - t0)
    return {"agent": spec.label, "n": n, "median_s": statistics.median(times), "min_s": min(times), "max_s": max(times)}


def episodes(agent: str, params: dict, trials: int, repeats: int, block: int | None = None) -> dict:
    """The first `trials` trials in blocks of `block` (default: all at once), each block run
    in-process and sandboxed in alternating order, `repeats` times; this process and its workers
    on one core, so that wall time is the run's whole CPU cost in either mode (a sandboxed
    worker and its agent share a core anyway, and an unpinned in-process run would borrow a
    second one). Timed from a warm-up trial's result to the block's last."""
    import os

    from dgbench.plugins import prepare_agent
    from dgbench.runner import LocalPool, RunSpec

    spec = prepare_agent(agent, params)
    block = block or trials
    blocks = [list(range(s, min(s + block, trials))) for s in range(0, trials, block)]
    warm = trials  # the first trial after the measured ones
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    except (AttributeError, OSError):
        pass
    rounds, decisions = [], 0
    for r in range(repeats):
        times = {"none": 0.0, "sandbox": 0.0}
        decisions = 0
        for b, ids in enumerate(blocks):
            for mode in (("none", "sandbox") if (r + b) % 2 == 0 else ("sandbox", "none")):
                outs, stamps = [], []
                for o in LocalPool(1).run(RunSpec("blocks_3_6", spec, agent_process=mode), [warm, *ids]):
                    outs.append(o)
                    stamps.append(time.perf_counter())
                times[mode] += stamps[-1] - stamps[0]
                decisions += sum(o.row.iterations for o in outs if o.row.trial_id != warm) if mode == "none" else 0
        rounds.append(times)
    share = [r["none"] / r["sandbox"] for r in rounds]
    return {"agent": spec.label, "trials": trials, "block": block, "decisions": decisions, "rounds": rounds,
            "episodes_per_s_none": trials / statistics.median(r["none"] for r in rounds),
            "episodes_per_s_sandbox": trials / statistics.median(r["sandbox"] for r in rounds),
            "sandbox_throughput_share": statistics.median(share),
            "sandbox_cost_ratio": statistics.median(r["sandbox"] / r["none"] for r in rounds)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--decisions", type=int, default=2000)
    ap.add_argument("--block", type=int, default=None, help="trials per alternation (default: all)")
    ap.add_argument("--agents", default="fixed,online_ik", help="comma-separated: fixed, online_ik, grid_search, ...")
    ap.add_argument("--startups", type=int, default=0, help="agent process start-ups to time (0: none)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    report = {"command": "benchmarks/sandbox_cost.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "per_decision": per_decision(args.decisions), "episodes": []}
    for r in report["per_decision"].values():
        print(f"{r['per']}: in-process {r['in_process_us']:.1f} us, sandboxed {r['sandboxed_us']:.1f} us "
              f"({r['overhead_us']:.1f} us more per {r['per']})")
    if args.startups:
        s = report["startup"] = startups(args.startups)
        print(f"agent process start and close ({s['agent']}): median {s['median_s']:.3f} s of {s['n']} "
              f"[{s['min_s']:.3f}, {s['max_s']:.3f}]")
    defaults = {"fixed": {"look_ahead": 2, "time_budget": 1}}
    for agent in filter(None, args.agents.split(",")):
        e = episodes(agent, defaults.get(agent, {}), args.trials, args.repeats, args.block)
        report["episodes"].append(e)
        print(f"{e['agent']}: {e['episodes_per_s_none']:.3f} episodes/s in-process, {e['episodes_per_s_sandbox']:.3f} "
              f"sandboxed ({e['decisions']} decisions): sandboxed throughput {e['sandbox_throughput_share']:.1%} of in-process, "
              f"cost {e['sandbox_cost_ratio']:.3f}x")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
