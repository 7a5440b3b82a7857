"""The lab's calibration of the virtual clock: what its operations really cost, measured.

Not part of a run: only `dgbench calibrate` imports this package (lazily), and it imports
nothing above the pipeline (the import contract in pyproject.toml holds both).
`fast_profile` times dgbench's own implementations against the ``fast`` profile;
`reference` writes the operations the way the paper's system ran them and times them
against the ``paper`` profile (`dgbench calibrate --reference`).
"""
