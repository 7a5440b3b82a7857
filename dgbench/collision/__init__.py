"""Collision checking for planning: the planning scene (the robot and the perceived obstacles),
its exact conservative broad phase and the compiled sphere kernel that certifies most
configurations free."""
