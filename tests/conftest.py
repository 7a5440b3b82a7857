import dgbench  # noqa: F401  first, so that it pins the numerics before anything loads numpy (dgbench/numerics.py)
