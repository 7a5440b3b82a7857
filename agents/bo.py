"""The paper's BO baseline: the fixed pair that won `dgbench tune bo` (SMAC3), read from its tuned file.

Reads ``dgbench/data/tuned/bo.json`` (or ``--param tuned=path.json``) exactly as the
``grid_search`` agent reads its own file, with the same refusal of a missing file or of
another dgbench version (``--param allow_stale=true`` to run it anyway). The paper found
(0.82 s, 0.78 s) in its simulator; that value is never used as a default.
"""

from __future__ import annotations

from dgbench_agents.grid_search import GridSearchAgent


class BOAgent(GridSearchAgent):
    """The pair found by `dgbench tune bo` (SMAC3, random forest + EI) on blocks_3_6 at every iteration (paper: BO)."""

    name = "bo"
    method = "bo"
