"""Tuning the fixed baselines: grid search and BO over (look-ahead, time budget), and their tuned files.

`grid` evaluates a grid of fixed pairs through the runner (resumable), `bo` runs SMAC3 over
the same space with each evaluation a runner run, and `tuned` reads and writes the small
versioned files (``dgbench/data/tuned/<method>.json``) that the ``grid_search`` and ``bo``
agents read. Nothing is imported here, so that `tuned` (standard library only) can be used
without the simulator or SMAC.
"""
