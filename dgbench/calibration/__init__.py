"""The lab's part of dgbench: what the product is measured against, and the measurements.

Not part of a run: among dgbench's parts only `dgbench calibrate` imports it (lazily), and it
imports nothing above the pipeline (the import contracts in pyproject.toml hold both).

- `fast_profile`: dgbench's own implementations timed against the virtual clock's ``fast``
  profile (`dgbench calibrate`).
- `reference`: the clock's operations written the way the paper's system ran them, timed
  against the ``paper`` profile (`dgbench calibrate --reference`, benchmarks/plan_calibration.py).
- `broad_phase_numpy`: the numpy broad phase that the compiled collision kernel is held to
  (tests/test_broad_phase.py) and measured against (benchmarks/residual_cost.py).
- `near_contact`: the configurations near contact that those two draw.
"""
