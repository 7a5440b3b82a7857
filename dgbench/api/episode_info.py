"""What an agent is told at the start of an episode: only what a real robot would know."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GraspSearch:
    """How the pipeline's grasp planner searches, so that agents can reason about its choices.

    ``grasps`` are the object's pre-generated grasps (TCP poses ``(x, y, z, qx, qy, qz, qw)``
    in the object's frame), in the planner's order; empty when the pipeline does not share them.
    """

    n_grasps: int = 5  # pre-generated grasps per object
    reuse_previous: bool = True  # the previous iteration's grasp first, while it has an IK
    grasps: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class EpisodeInfo:
    """Given to `Agent.reset`. No ground truth: no trajectory, no obstacle list, no robot start,
    and no trial id (an agent is not told which frozen trial it is in).

    ``seed`` is for the agent's own randomness (derived from the trial and the purpose
    "agent"), so an agent that draws from ``numpy.random.default_rng(info.seed)`` is
    deterministic per trial, whatever the worker. It is a function of the trial's seed, as is
    everything the robot perceives: on a public suite a determined agent can still work out
    the trial from them; official scores come from a hidden suite (``dgbench make-scenarios``).
    """

    setup: str
    seed: int
    object: str
    grasp_search: GraspSearch = GraspSearch()
