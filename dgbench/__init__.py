"""dgbench: a benchmark for dynamic grasping meta-controllers."""

from .numerics import pin as _pin

_pin()  # before anything loads numpy: the libraries read their code paths when they load (numerics.py)

__version__ = "0.3.0"
