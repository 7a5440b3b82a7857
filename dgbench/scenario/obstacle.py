"""Obstacle description shared by the scenario files and the simulator (numpy-free dataclass)."""

from __future__ import annotations

from dataclasses import dataclass

SHAPES = ("box", "cylinder", "trapezoid")


@dataclass(frozen=True)
class Obstacle:
    """One static obstacle.

    `size` is the full extent of the shape's local bounding box (x, y, z), which is also what
    perception reports. box: side lengths. cylinder: (2r, 2r, height), axis along local z.
    trapezoid: a prism whose cross-section in the local x-y plane is an isosceles trapezoid,
    `size[0]` wide at local y = +size[1]/2, `narrow_width` wide at y = -size[1]/2, and
    `size[2]` thick along z (the parts of the circular shelf in `cluttered_household`).
    The pose is the centre of the bounding box; quaternion (x, y, z, w).
    """

    shape: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    size: tuple[float, float, float]
    narrow_width: float = 0.0
