"""Scenarios: the setups and their seeded generators, the frozen suite files (format, loading,
generation), conveyor trajectories, the YCB objects with their grasps, and obstacles (no simulator)."""
