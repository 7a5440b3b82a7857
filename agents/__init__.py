"""dgbench's built-in agents, written exactly as third-party plugins: they import only `dgbench.api`.

Registered as entry points of group ``dgbench.agents`` in dgbench's pyproject.toml:
``random`` (`RandomAgent`) and ``fixed`` (`FixedAgent`, which with the paper's tuned values
is the Grid-search and BO baseline).
"""
