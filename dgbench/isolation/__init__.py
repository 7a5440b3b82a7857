"""Agents in a process of their own: what the simulator shares with them, and what they may use.

* `wire`: the messages (pickles towards the agent, plain JSON back, checked);
* `confine`: the kernel's limits on the agent's process (rlimits, capabilities, Landlock);
* `agent_side`: the agent's process (confined, then built, then a forked child per episode);
* `host`: the benchmark's side (`AgentProcess`, `RemoteAgent`, the CPU rule, `prepare`).
"""
