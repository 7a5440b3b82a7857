"""Trials on a Ray cluster: the runner's `Executor` with Ray actors as its workers.

Each actor is one worker exactly as `runner.LocalPool` starts them (`runner._init`: the setup,
the grasps, the agent or its confined process, the prebuilt world, numerics checked against the
driver's), so every trial still runs in a child forked from it that seeds OMPL first: a trial's
rows depend on the trial alone, whichever node runs it. Results come back to the driver, which
appends them to the same crash-safe store as a local run (`runner.run`), so a run resumes with
either executor. An actor that dies (its node lost, its process killed) loses only its trial in
flight, which runs again on another actor, up to ``retries`` times, after which it is stored as
an error naming how it was lost.

The pinned numerics (`numerics.PINNED`) go to every Ray worker as environment variables, since
they must be set before a process loads numpy. Needs ``pip install 'dgbench[ray]'``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

from .runner import TrialOutput, WorkerStartError, _error_row, resolved


class RayUnavailable(RuntimeError):
    """Ray is not installed, or the cluster cannot be reached."""


def _ray():
    try:
        import ray
    except ImportError:
        raise RayUnavailable("the ray executor needs Ray: pip install 'dgbench[ray]'") from None
    return ray


class _Actor:
    """One worker on a Ray node (wrapped by ``ray.remote`` in `RayPool`)."""

    def __init__(self, spec):
        from . import runner

        runner._init(spec)
        self.error = runner._INIT_ERROR

    def node(self) -> str:
        import ray

        return ray.get_runtime_context().get_node_id()

    def run(self, trial_id: int) -> TrialOutput:
        from . import runner

        if self.error is not None:
            raise WorkerStartError(f"a worker could not start: {self.error}")
        return runner.run_trial(trial_id)


class RayPool:
    """Workers as Ray actors, one CPU each; `address` None starts a local Ray instance.

    ``workers`` None: as many actors as the cluster has CPUs."""

    def __init__(self, workers: int | None = None, address: str | None = None, retries: int = 3):
        self.workers, self.address, self.retries = workers, address, retries
        self.dashboard_url: str | None = None
        self.nodes: set[str] = set()  # the nodes its actors ran on
        self.lost = 0  # trials lost in flight with their actor, and run again

    def connect(self):
        """Joins (or starts) the cluster; returns the ray module. Idempotent."""
        ray = _ray()
        if not ray.is_initialized():
            from .numerics import PINNED

            env = {k: os.environ[k] for k in PINNED if k in os.environ}
            try:
                ctx = ray.init(address=self.address, runtime_env={"env_vars": env}, log_to_driver=False,
                               include_dashboard=None, configure_logging=False)
            except (ConnectionError, RuntimeError, ValueError) as e:
                raise RayUnavailable(f"cannot join the Ray cluster at {self.address or 'a new local instance'}: {e}") from None
            self.dashboard_url = getattr(ctx, "dashboard_url", None) or None
        return ray

    def cluster_cpus(self) -> int:
        ray = self.connect()
        return int(ray.cluster_resources().get("CPU", 1))

    def run(self, spec, trial_ids: list[int]) -> Iterator[TrialOutput]:
        if not trial_ids:
            return
        ray = self.connect()
        spec = resolved(spec)
        remote = ray.remote(num_cpus=1, max_restarts=0)(_Actor)
        n = min(self.workers or self.cluster_cpus(), len(trial_ids))
        todo = list(reversed(trial_ids))
        deaths: dict[int, int] = {}
        running: dict[object, tuple[object, int]] = {}  # a trial's result ref -> (actor, trial)
        starting: dict[object, object] = {}  # a new actor's readiness ref -> actor (it gets trials once up)
        idle: list[object] = []
        actors: list[object] = []

        def start() -> None:
            actor = remote.remote(spec)
            actors.append(actor)
            starting[actor.node.remote()] = actor

        def feed(actor) -> None:
            if todo:
                trial = todo.pop()
                running[actor.run.remote(trial)] = (actor, trial)
            else:
                idle.append(actor)

        try:
            for _ in range(n):
                start()
            # A replacement may wait for a CPU that never frees (its node is gone and the others are
            # busy): the run ends when no trial is left, whatever is still starting.
            while running or (todo and starting):
                ref = ray.wait(list(running) + list(starting), num_returns=1)[0][0]
                if ref in starting:
                    actor = starting.pop(ref)
                    try:
                        self.nodes.add(ray.get(ref))
                    except ray.exceptions.RayActorError:
                        if todo:
                            start()
                        continue
                    feed(actor)
                    continue
                actor, trial = running.pop(ref)
                try:
                    out = ray.get(ref)
                except ray.exceptions.RayActorError as e:  # the actor (or its node) is gone with this trial
                    self.lost += 1
                    deaths[trial] = deaths.get(trial, 0) + 1
                    if deaths[trial] > self.retries:
                        yield self._given_up(spec, trial, deaths[trial], e)
                    else:
                        todo.append(trial)
                        if idle:
                            feed(idle.pop())
                        else:
                            start()
                    continue
                except ray.exceptions.RayTaskError as e:
                    cause = e.as_instanceof_cause()
                    if isinstance(cause, WorkerStartError):
                        raise WorkerStartError(str(cause).splitlines()[-1]) from None
                    raise
                yield out
                feed(actor)
        finally:
            for a in actors:
                ray.kill(a, no_restart=True)

    @staticmethod
    def _given_up(spec, trial_id: int, times: int, e: Exception) -> TrialOutput:
        from .scenario.suites import load_setup

        seed = load_setup(spec.setup, spec.scenarios_dir).trials[trial_id].seed
        return _error_row(spec, trial_id, seed, f"Ray worker lost {times} times running this trial (last: "
                          f"{type(e).__name__})")

    def close(self) -> None:
        ray = _ray()
        if ray.is_initialized():
            ray.shutdown()
