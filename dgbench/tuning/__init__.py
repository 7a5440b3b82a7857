"""Tuning the fixed baselines: grid search and BO over (look-ahead, time budget).

`grid` evaluates a grid of fixed pairs through the runner (resumable) and `bo` runs SMAC3 over
the same space, each evaluation a runner run; both write the small versioned tuned file
(``dgbench/data/tuned/<method>.json``, `tuned_file`) whose format and reader are the agent API's
(`dgbench.api.tuned`), since the ``grid_search`` and ``bo`` agents read it. Nothing is
imported here.
"""
