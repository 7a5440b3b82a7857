"""The paper's Grid-search baseline: the fixed pair that won `dgbench tune grid`, read from its tuned file.

The pair is not written here: it is dgbench's own result, read at construction from
``dgbench/data/tuned/grid_search.json`` (package data) or from ``--param tuned=path.json``,
through the agent API's `tuned_pair` (the tuned file's one reader and validator). The paper
found (2 s, 1 s) in its simulator; that value is never used as a silent default. Without the
file the agent refuses to start, naming the file and the command that makes it.

Benchmark version. A tuned file records the dgbench version it was tuned under (every change
to what an episode does bumps it). A file of another version is refused: the pair that was
best then need not be best now, and a ``grid_search`` row must mean "tuned on this benchmark".
``--param allow_stale=true`` runs it anyway; that parameter is part of the results' label
(``grid_search_allow_stale=true``), so such rows never pass for the tuned baseline. (The
agent sees the dgbench version only; the suite checksum and cost model in the full benchmark
version are checked by `dgbench tune`, which refuses to resume runs of another version.)

Note that the results of ``grid_search`` are named by the agent alone, not by its pair:
after re-tuning, move the old ``results/<setup>/grid_search.*`` away before running again.
"""

from __future__ import annotations

from dgbench.api import Agent, MetaParams, Observation, tuned_pair


class GridSearchAgent(Agent):
    """The pair found by `dgbench tune grid` on blocks_3_6 at every iteration (paper: Grid-search)."""

    name = "grid_search"
    method = "grid_search"

    def __init__(self, tuned: str | None = None, allow_stale: bool = False) -> None:
        self.tuned = tuned_pair(self.method, tuned, allow_stale)
        self._params = MetaParams(self.tuned.look_ahead, self.tuned.time_budget)

    def act(self, obs: Observation) -> MetaParams:
        return self._params

    @classmethod
    def reads(cls) -> str:
        from dgbench.api.tuned import TunedFileError, default_path, read

        path = default_path(cls.method)
        try:
            t = read(path, cls.method)
        except TunedFileError:
            return f"dgbench/data/tuned/{path.name} (missing or unreadable)"
        return (f"dgbench/data/tuned/{path.name}: T_L = {t.look_ahead:g} s, T_T = {t.time_budget:g} s "
                f"(dgbench {t.dgbench_version})")
