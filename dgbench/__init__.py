"""dgbench: a benchmark for dynamic grasping meta-controllers."""

__version__ = "0.2.0"
