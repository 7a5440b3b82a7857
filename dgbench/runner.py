"""Running an agent on a setup's frozen trials: worker processes, forked episodes, resumable.

Each worker is a fresh (spawned) interpreter that loads the simulator and the grasps once,
and the agent: by default in a confined process of its own (`dgbench.isolation`: the worker,
its episodes and that process then share one core), with ``agent_process="none"`` in the
worker itself. Every trial then runs in a child forked from the worker, whose first act is to
seed OMPL's process-global generator from the trial's seed. That makes a trial's rows depend on
the trial alone, whatever the worker count or order, and a crash inside PyBullet or the agent
kills one child, not the run. Finished trials are appended to a crash-safe `ResultStore` in
small batches; after kill -9 the same command skips what is stored and carries on. What confined
the agent (`confinement.Sandbox`, reported by the workers' agent processes) goes into run.json.

The pool is behind the `Executor` interface (`submit` trials, iterate results as they come)
so that a distributed engine can take its place.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

from . import __version__
from .confinement import Sandbox, UnconfinedError, check
from .isolation.host import AgentProcess, Limits
from .numerics import fingerprint
from .plugins import AgentSpec
from .results.store import ITERATION_POLICIES, IterationRow, ResultStore, RunMeta, TrialRow, keeps_iterations

BATCH_SECONDS = 2.0  # flush finished trials to disk at least this often
BATCH_TRIALS = 25
# "sandbox": each worker's agent runs in a confined process of its own (dgbench.isolation), the
# default; "none": in the episode's process, for debugging and training (no limits, no isolation).
AGENT_PROCESSES = ("sandbox", "none")


@dataclass(frozen=True)
class RunSpec:
    """Everything a worker needs to run trials of one (setup, agent) pair. The agent travels whole
    (a resolved `AgentSpec`: name, converted parameters, label); the benchmark version is the
    runner's to compute (`resolved`): a caller leaves it empty, or gives one to be checked."""

    setup: str
    agent: AgentSpec
    clock: str = "virtual"
    scenarios_dir: str | None = None
    cost: str = "paper"  # the virtual clock's cost profile (clock.PROFILES)
    iterations: str = "full"  # which trials' iteration rows are stored (results.ITERATION_POLICIES); rows are the same
    benchmark_version: str = ""  # suite checksum + cost profile + dgbench: filled in by `resolved`
    numerics: str = ""  # the driver's numerics.fingerprint(); a worker with other numerics refuses to start
    trial_timeout: float = 1800.0  # s of wall clock per trial before its episode is killed (an error row); not in the rows
    agent_process: str = "sandbox"  # AGENT_PROCESSES: the agent in a confined process of its own, or in the episode's
    limits: Limits = Limits()  # what a sandboxed agent may use (isolation.host.Limits); not in the rows

    def __post_init__(self):
        if self.iterations not in ITERATION_POLICIES:
            raise ValueError(f"iterations={self.iterations!r}: one of {', '.join(ITERATION_POLICIES)}")
        if self.agent_process not in AGENT_PROCESSES:
            raise ValueError(f"agent_process={self.agent_process!r}: one of {', '.join(AGENT_PROCESSES)}")

    @property
    def agent_label(self) -> str:
        """The results' name of the agent with its parameters (`AgentSpec.label`)."""
        return self.agent.label


def resolved(spec: RunSpec) -> RunSpec:
    """`spec` with its benchmark version (and the driver's numerics) filled in; a version given
    that is not this code's is refused (RuntimeError): rows of two versions never mix."""
    from .pipeline.clock import profile
    from .scenario.suites import load_setup

    here = benchmark_version(load_setup(spec.setup, spec.scenarios_dir).checksum, profile(spec.cost).version)
    if spec.benchmark_version and spec.benchmark_version != here:
        raise RuntimeError(f"the run asks for benchmark version {spec.benchmark_version}; this dgbench runs {here}")
    return replace(spec, benchmark_version=here, numerics=spec.numerics or fingerprint())


@dataclass(frozen=True)
class TrialOutput:
    trial_id: int
    row: TrialRow
    iterations: list[IterationRow]
    sandbox: Sandbox | None = None  # what confined the agent of the worker that ran it (never part of the rows)


class Executor(Protocol):
    """Runs trials of one spec; yields outputs in completion order."""

    def run(self, spec: RunSpec, trial_ids: list[int]) -> Iterator[TrialOutput]: ...


# ------------------------------------------------------------------ worker side


class _Worker:
    """State of one worker process (built once per process by the pool initialiser)."""

    def __init__(self, spec: RunSpec):
        from .pipeline.clock import profile
        from .pipeline.episode import EpisodeConfig
        from .scenario.grasps import load_grasps
        from .scenario.suites import load_setup

        if spec.numerics and fingerprint() != spec.numerics:
            raise RuntimeError(f"this worker's numerics ({fingerprint()}) are not the run's ({spec.numerics})")
        self.spec = spec
        self.scenario = load_setup(spec.setup, spec.scenarios_dir)
        self.grasps = load_grasps()
        self.config = EpisodeConfig(clock=spec.clock, cost=profile(spec.cost), benchmark_version=spec.benchmark_version)
        # The agent is built where it runs: here, or (the default) only in its confined process.
        self.agent = spec.agent.build() if spec.agent_process == "none" else None
        self.host = AgentProcess(spec.agent, spec.limits) if spec.agent_process == "sandbox" else None
        from .pipeline.episode import Prebuilt, warm_up
        from .sim.assets import robot_urdf
        from .sim.robot import Robot  # noqa: F401  (warm the URDF cache before forking)

        robot_urdf()
        warm_up()
        # Built once here, copied into every forked episode untouched (the parent never steps it).
        self.prebuilt = Prebuilt.build()


_WORKER: _Worker | None = None  # one per worker process, set by the pool initialiser
_INIT_ERROR: str | None = None


class WorkerStartError(RuntimeError):
    """A worker could not load the setup, the grasps or the agent: the run stops, nothing is stored."""


def _init(spec: RunSpec, core: int | None = None) -> None:
    # An initialiser that raises makes multiprocessing respawn the worker forever; keep the
    # error and report it from the first task instead.
    global _WORKER, _INIT_ERROR
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    _die_with_parent()
    if core is not None and spec.agent_process == "sandbox":
        # A sandboxed worker, its episodes and its agent's process share one core: they take turns, and
        # waking a process on another core costs several times a switch on one (isolation.host).
        try:
            os.sched_setaffinity(0, {core})
        except (OSError, AttributeError):
            pass
    try:
        from .sim.assets import import_pybullet_quietly

        import_pybullet_quietly()
        _WORKER = _Worker(spec)
    except Exception as e:
        _INIT_ERROR = f"{type(e).__name__}: {e}"


def _episode_in_child(w: _Worker, trial_id: int, agent, observer=None) -> TrialOutput:
    from .pipeline.episode import run_episode
    from .pipeline.motion_planner import seed_ompl
    from .seeding import derive_seed

    trial = w.scenario.trials[trial_id]
    seed_ompl(derive_seed(trial.seed, "planner"))
    result = run_episode(w.spec.setup, trial, agent, w.spec.agent_label, w.grasps[trial.object], w.config,
                         prebuilt=w.prebuilt, observer=observer)
    return TrialOutput(trial_id, result.trial, result.iterations)


def _error_output(w: _Worker, trial_id: int, message: str) -> TrialOutput:
    return _error_row(w.spec, trial_id, w.scenario.trials[trial_id].seed, message)


def _error_row(spec: RunSpec, trial_id: int, seed: int, message: str) -> TrialOutput:
    row = TrialRow.of_error(message, setup=spec.setup, trial_id=trial_id, agent=spec.agent_label,
                            benchmark_version=spec.benchmark_version, clock=spec.clock, seed=seed)
    return TrialOutput(trial_id, row, [])


def _die_with_parent() -> None:
    """Linux: end this process when its parent dies (a kill -9 of the run leaves no orphans
    computing trials nobody will store)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def run_trial(trial_id: int) -> TrialOutput:
    """In a worker: fork, run the episode in the child, read its result through a pipe."""
    return _forked(_episode_in_child, trial_id)


def _forked(episode: Callable[..., TrialOutput], trial_id: int, *args) -> TrialOutput:
    """In a worker: ``episode(worker, trial_id, agent, *args)`` in a forked child, its result read
    back through a pipe (an error row if the child raised or died). ``agent`` is the worker's own
    (``--agent-process none``) or a child of its agent process opened for this episode."""
    if _INIT_ERROR is not None:
        raise WorkerStartError(f"a worker could not start: {_INIT_ERROR}")
    w = _WORKER
    assert w is not None, "run_trial outside a worker"
    if w.host is None:
        agent = w.agent
    else:
        try:
            agent = w.host.episode()
        except Exception as e:  # noqa: BLE001  (its process would not open an episode: this trial's error)
            return _error_output(w, trial_id, f"agent '{w.spec.agent_label}': its process could not open an episode: {e}")
    try:
        out = _fork_episode(w, episode, trial_id, agent, *args)
    finally:
        if w.host is not None:
            agent.finish()  # the episode's agent child, and anything it started in its group
    # As the agent's process reports it now (`episode` restarts a process that died).
    return replace(out, sandbox=Sandbox.in_process() if w.host is None else _sandbox_of(w.host))


def _fork_episode(w: _Worker, episode: Callable[..., TrialOutput], trial_id: int, agent, *args) -> TrialOutput:
    r, wfd = os.pipe()
    pid = os.fork()
    if pid == 0:  # child
        _die_with_parent()
        os.close(r)
        try:
            out = episode(w, trial_id, agent, *args)
        except BaseException as e:  # a pipeline bug: record it against the trial, loudly
            tb = traceback.format_exc(limit=6)
            out = _error_output(w, trial_id, f"pipeline error {type(e).__name__}: {e}\n{tb}")
        data = pickle.dumps(out)
        with os.fdopen(wfd, "wb") as f:
            f.write(data)
        os._exit(0)
    os.close(wfd)
    if w.host is not None:
        agent.detach()  # the episode holds its own copy of the socket
    data = _read_until(r, time.monotonic() + w.spec.trial_timeout)
    if data is None:  # still running at the limit: an agent that hangs, most likely
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        return _error_output(w, trial_id, f"the episode ran past the {w.spec.trial_timeout:g} s wall-clock limit per "
                             "trial (--trial-timeout) and was killed: an agent that blocks or loops?")
    _, status = os.waitpid(pid, 0)
    if data:
        return pickle.loads(data)
    how = f"signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status) else f"exit status {os.WEXITSTATUS(status)}"
    return _error_output(w, trial_id, f"episode process died ({how}) without a result")


def _read_until(fd: int, deadline: float) -> bytes | None:
    """All of a pipe until its writer closes it, or None at the deadline (the fd is closed either way)."""
    import select

    chunks = []
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                return None
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                return b"".join(chunks)
            chunks.append(chunk)
    finally:
        os.close(fd)


def _serve(spec: RunSpec, conn, core: int | None = None) -> None:
    """A worker process: build once, then run the trials the driver sends, one at a time."""
    _init(spec, core)
    while True:
        try:
            trial_id = conn.recv()
        except EOFError:  # the driver is gone
            return
        if trial_id is None:
            if _WORKER is not None and _WORKER.host is not None:
                _WORKER.host.close()  # its process closes the agent; its scratch folder goes
            close = getattr(_WORKER.agent if _WORKER is not None else None, "close", None)
            if callable(close):  # an in-process agent's end
                close()
            return
        try:
            conn.send(("done", run_trial(trial_id)))
        except WorkerStartError as e:
            conn.send(("start_error", str(e)))
            return


class LocalPool:
    """Worker processes on this machine (spawned, so none inherits a used OMPL generator).

    Each worker holds one trial at a time. A worker that dies (kill -9, the OOM killer) loses
    only its trial in flight: a new worker takes its place and the trial runs again, up to
    ``retries`` times, after which it is stored as an error naming how the worker died. The
    run never waits on a dead process."""

    def __init__(self, workers: int, retries: int = 3):
        self.workers = max(1, workers)
        self.retries = retries

    def run(self, spec: RunSpec, trial_ids: list[int]) -> Iterator[TrialOutput]:
        from multiprocessing.connection import wait

        if not trial_ids:
            return
        spec = resolved(spec)
        ctx = mp.get_context("spawn")
        todo = list(reversed(trial_ids))  # pop() takes them in the order given
        deaths: dict[int, int] = {}
        slots: dict[object, list] = {}  # conn -> [process, trial in flight or None]

        cores = _cores_by_load() if spec.agent_process == "sandbox" else []
        pinned: dict[object, int] = {}  # conn -> the core its worker is pinned to

        def start() -> None:
            mine, theirs = ctx.Pipe()
            # The core with the fewest of our workers, the idlest first (another run may hold some).
            core = min(cores, key=lambda c: (list(pinned.values()).count(c), cores.index(c))) if cores else None
            proc = ctx.Process(target=_serve, args=(spec, theirs, core), daemon=True)
            proc.start()
            theirs.close()
            slots[mine] = [proc, None]
            if core is not None:
                pinned[mine] = core

        def feed(conn) -> None:
            slot = slots[conn]
            if todo:
                slot[1] = todo.pop()
                conn.send(slot[1])
            else:
                slot[1] = None

        try:
            for _ in range(min(self.workers, len(trial_ids))):  # never more workers than trials
                start()
            for conn in list(slots):
                feed(conn)
            while any(slot[1] is not None for slot in slots.values()):
                busy = [c for c, slot in slots.items() if slot[1] is not None]
                for conn in wait(busy + [slots[c][0].sentinel for c in busy]):
                    if conn not in slots:  # a sentinel: its connection is read (EOF) below
                        continue
                    proc, trial = slots[conn]
                    try:
                        kind, payload = conn.recv()
                    except (EOFError, OSError):  # the worker died with this trial in flight
                        proc.join()
                        del slots[conn]
                        pinned.pop(conn, None)
                        deaths[trial] = deaths.get(trial, 0) + 1
                        how = _death(proc.exitcode)
                        if deaths[trial] > self.retries:
                            yield self._given_up(spec, trial, how, deaths[trial])
                        else:
                            todo.append(trial)
                        if todo:
                            start()
                            feed(list(slots)[-1])
                        continue
                    if kind == "start_error":
                        raise WorkerStartError(payload)
                    yield payload
                    feed(conn)
        finally:
            for conn, (proc, _) in slots.items():
                try:
                    conn.send(None)
                except OSError:
                    pass
            for conn, (proc, _) in slots.items():
                proc.join(timeout=5)
                if proc.is_alive():
                    proc.terminate()
                    proc.join()
                conn.close()

    @staticmethod
    def _given_up(spec: RunSpec, trial_id: int, how: str, times: int) -> TrialOutput:
        from .scenario.suites import load_setup

        seed = load_setup(spec.setup, spec.scenarios_dir).trials[trial_id].seed
        return _error_row(spec, trial_id, seed, f"worker process died {times} times running this trial (last: {how})")


def _cores_by_load(sample: float = 0.1) -> list[int]:
    """The cores this process may use, the idlest first (busy share over ``sample`` s, from
    /proc/stat), so that sandboxed workers pinned to one core each avoid those another job keeps
    busy; in index order where that cannot be read."""
    try:
        allowed = sorted(os.sched_getaffinity(0))
    except AttributeError:
        return []

    def busy() -> dict[int, tuple[int, int]]:
        out = {}
        with open("/proc/stat") as f:
            for line in f:
                name, *ticks = line.split()
                if name.startswith("cpu") and name[3:].isdigit():
                    v = [int(x) for x in ticks]
                    out[int(name[3:])] = (sum(v) - v[3] - (v[4] if len(v) > 4 else 0), sum(v))  # not idle/iowait, all
        return out

    try:
        a = busy()
        time.sleep(sample)
        b = busy()
    except (OSError, ValueError, IndexError):
        return allowed
    share = {c: (b[c][0] - a[c][0]) / max(b[c][1] - a[c][1], 1) for c in allowed if c in a and c in b}
    return sorted(allowed, key=lambda c: (round(share.get(c, 0.0), 1), c))


def _death(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        return f"signal {-exitcode}"
    return f"exit status {exitcode}"


def run_in_worker(spec: RunSpec, episode: Callable[..., TrialOutput], trial_id: int, *args) -> TrialOutput:
    """One trial through a worker of its own, as the pool runs it (spawned, forked, OMPL seeded
    first), with ``episode(worker, trial_id, *args)`` in the child in place of the plain episode:
    e.g. one that renders as it goes. ``episode`` must be importable (it is pickled by name)."""
    ctx = mp.get_context("spawn")
    with ctx.Pool(1, initializer=_init, initargs=(resolved(spec),)) as pool:
        return pool.apply(_forked, (episode, trial_id, *args))


# ------------------------------------------------------------------ driver side


@dataclass
class RunProgress:
    """Counts for the progress bar: `done` includes the `resumed` trials found stored;
    `successes` and `errors` count this run's trials only."""

    done: int = 0
    resumed: int = 0
    successes: int = 0
    errors: int = 0
    total: int = 0


def run(spec: RunSpec, n_trials: int, out_dir: str, executor: Executor, on_result: Callable[[TrialOutput, RunProgress], None] | None = None,
        *, allow_unconfined: Iterable[str] | None = None, on_sandbox: Callable[[Sandbox], None] | None = None,
        held: frozenset[Path] = frozenset()) -> ResultStore:
    """Runs the first `n_trials` trials not yet stored, appending as they finish; returns the
    consolidated store.

    What confined the agent is recorded in run.json (`confinement.Sandbox`, from the workers'
    agent processes). With ``allow_unconfined`` (the mechanisms the caller gives up, `dgbench run
    --allow-unconfined`), a probe agent process is started first, ``on_sandbox`` is told what it
    has, and a sandboxed run missing any other required mechanism is refused (`UnconfinedError`)
    before a trial runs, as is one whose worker reports such a gap later. ``held``: the lock files
    the caller already holds (`run_lock`), not taken twice."""
    spec = resolved(spec)
    meta = RunMeta(spec.setup, spec.agent_label, spec.benchmark_version, spec.clock, _spec_text(spec), n_trials,
                   __version__, spec.numerics, spec.cost, dict(spec.agent.params), spec.iterations, spec.agent.identity)
    store = ResultStore(out_dir, spec.setup, spec.agent_label, meta)
    with _exclusive(store, held):
        return _run_locked(spec, n_trials, store, meta, executor, on_result, allow_unconfined, on_sandbox)


class RunLockedError(RuntimeError):
    """Another process is writing the same run."""


def lock_name(agent_spec: str, params: Mapping[str, object]) -> str:
    """The name of a run's lock, found without running any of the agent's code, so that a second
    run of the same command refuses before the agent's preparation: for an entry-point name, the
    results label itself (`agent_label` of the name and the parameters as given; the runner's own
    lock is then the same file); for ``file.py:Class``, whose label needs the class (so an import),
    ``file~`` and a digest of the resolved file, class and parameters."""
    import hashlib

    from .api.label import agent_label

    if ":" not in agent_spec:
        return agent_label(agent_spec, dict(params))
    file_text, _, cls = agent_spec.rpartition(":")
    where = f"{Path(file_text).expanduser().resolve()}:{cls}|{agent_label('', dict(params))}"
    return "file~" + hashlib.sha256(where.encode()).hexdigest()[:16]


@contextmanager
def run_lock(out_dir: str | os.PathLike, setup: str, agent_spec: str, params: Mapping[str, object]) -> Iterator[frozenset[Path]]:
    """Holds the lock of a run of ``agent_spec`` (`lock_name`) in ``out_dir/setup`` for as long as
    the block lasts, and yields it (for `run`'s ``held``): taken before the agent is prepared.
    RunLockedError if another process holds it."""
    folder = Path(out_dir) / setup
    name = lock_name(agent_spec, params)
    what = folder / f"{name}.parquet" if ":" not in agent_spec else f"{folder} (a run of {agent_spec})"
    path = folder / f".{name}.lock"
    with _flock(path, what):
        yield frozenset({path})


@contextmanager
def _exclusive(store: ResultStore, held: frozenset[Path] = frozenset()):
    """Hold ``.<agent>.lock`` in the run's folder while writing it: two runs of one (setup, agent)
    into one folder would both compute every trial. An flock dies with its process, so a killed
    run leaves no stale lock."""
    path = store.folder / f".{store.agent}.lock"
    if path in held:
        yield
        return
    with _flock(path, store.trials_path):
        yield


@contextmanager
def _flock(path: Path, what: object):
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise RunLockedError(f"{what}: being written by {holder}; wait for it to finish, or pass "
                                 "another --out") from None
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()}")
        f.flush()
        yield


def probe_sandbox(spec: RunSpec) -> Sandbox:
    """What a worker's agent process will have: one started (the agent built in it) and closed."""
    if spec.agent_process == "none":
        return Sandbox.in_process()
    process = AgentProcess(spec.agent, spec.limits)
    try:
        return _sandbox_of(process)
    finally:
        process.close()


def _sandbox_of(process: AgentProcess) -> Sandbox:
    """What the host found in force on an agent process (`AgentProcess.enforced`, `.skipped`, `.reasons`)."""
    return Sandbox.of(process.enforced, process.skipped, process.reasons)


def _with_sandbox(meta: RunMeta, sandbox: Sandbox | None) -> RunMeta:
    if sandbox is None:
        return meta
    return replace(meta, confinement_enforced=list(sandbox.enforced), confinement_skipped=list(sandbox.skipped),
                   confined=sandbox.confined)


def _run_locked(spec: RunSpec, n_trials: int, store: ResultStore, meta: RunMeta, executor: Executor,
                on_result: Callable[[TrialOutput, RunProgress], None] | None,
                allow_unconfined: Iterable[str] | None = None,
                on_sandbox: Callable[[Sandbox], None] | None = None) -> ResultStore:
    old = store.read_meta()
    if old is not None and old.benchmark_version != spec.benchmark_version:
        raise RuntimeError(
            f"{store.run_path} holds results of benchmark version {old.benchmark_version}, this run is "
            f"{spec.benchmark_version}; move them away or pass another --out"
        )
    done = store.done_ids()
    if old is not None and old.numerics != spec.numerics and done:
        raise RuntimeError(
            f"{store.run_path} holds trials of other numerics ({old.numerics or 'made before dgbench recorded them'}), "
            f"this process has {spec.numerics}: their rows may differ in the last bits, so they are not mixed; "
            "move them away or pass another --out"
        )
    if old is not None and done and old.agent_identity and spec.agent.identity and old.agent_identity != spec.agent.identity:
        raise RuntimeError(
            f"{store.run_path} holds trials of another agent named {spec.agent_label} ({old.agent_identity}); this one is "
            f"{spec.agent.identity}: move them away or pass another --out (a run resumes only the same agent's code)")
    # The stored trials' sandbox: what their run.json says, unknown (not confined) if it says nothing.
    sandbox = (Sandbox.of_meta(old) or Sandbox.unknown()) if old is not None and done else None
    if old is not None and done:
        policy = old.iterations if old.iterations == spec.iterations else "mixed"
        meta = replace(old if old.n_trials >= n_trials else meta, iterations=policy,
                       agent_identity=old.agent_identity or spec.agent.identity)
    allowed = None if allow_unconfined is None else frozenset(allow_unconfined)
    if allowed is not None and any(k not in done for k in range(n_trials)):  # before a trial of this run starts
        probed = probe_sandbox(spec)
        if on_sandbox:
            on_sandbox(probed)
        check(probed, allowed)
        sandbox = probed.merged(sandbox) if sandbox is not None else probed
    meta = _with_sandbox(meta, sandbox)
    store.write_meta(meta)
    store.meta = meta  # what the consolidated files carry too (a shorter rerun does not shrink n_trials)
    todo = [k for k in range(n_trials) if k not in done]
    resumed = len([k for k in done if k < n_trials])
    progress = RunProgress(done=resumed, resumed=resumed, total=n_trials)
    batch: list[TrialOutput] = []
    last = time.monotonic()
    started, t0 = time.time(), time.monotonic()

    def flush():
        nonlocal batch, last
        if batch:
            store.append([o.row for o in batch],
                         [r for o in batch if keeps_iterations(spec.iterations, o.trial_id) for r in o.iterations])
            batch = []
        last = time.monotonic()

    try:
        for out in executor.run(spec, todo):
            if out.sandbox is not None and (sandbox is None or sandbox.merged(out.sandbox) != sandbox):
                sandbox = out.sandbox if sandbox is None else sandbox.merged(out.sandbox)
                meta = _with_sandbox(meta, sandbox)
                store.meta = meta  # before its trial is stored: the parts carry it too
                store.write_meta(meta)
                if allowed is not None:
                    try:
                        check(out.sandbox, allowed)
                    except UnconfinedError as e:
                        batch.append(out)  # it ran: stored, and its run recorded as not confined
                        raise UnconfinedError(f"a worker's agent process: {e}") from None
            batch.append(out)
            progress.done += 1
            progress.successes += out.row.success
            progress.errors += out.row.outcome == "error"
            if on_result:
                on_result(out, progress)
            if len(batch) >= BATCH_TRIALS or time.monotonic() - last > BATCH_SECONDS:
                flush()
    finally:
        flush()  # whatever finished is kept, even on Ctrl-C
        _record_stretch(store, started, time.monotonic() - t0, progress.done - resumed, executor)
    if store.has_parts() or not store.trials_path.exists():  # nothing new: the stored files stay as they are
        store.consolidate()
    return store


def _record_stretch(store: ResultStore, started: float, seconds: float, trials: int, executor: Executor) -> None:
    """The stretch in the run's ledger (a pass that ran nothing is not one); a ledger that cannot
    be written is a warning, never a lost run."""
    if trials <= 0:
        return
    iso = lambda t: time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))  # noqa: E731
    record = {"start": iso(started), "end": iso(started + seconds), "seconds": round(seconds, 3), "trials": trials,
              "executor": type(executor).__name__, "workers": getattr(executor, "workers", None),
              "dgbench_version": __version__}
    try:
        store.append_stretch(record)
    except OSError as e:
        print(f"warning: could not record this stretch's wall time in {store.stretches_path}: {e}", file=sys.stderr)


def _spec_text(spec: RunSpec) -> str:
    params = " ".join(f"--param {k}={v}" for k, v in spec.agent.params)
    return f"{spec.agent.spec} {params}".strip()


def benchmark_version(scenario_checksum: str, cost_version: str) -> str:
    """Suite + cost model + code: results of different versions are never compared."""
    return f"suite-{scenario_checksum[:12]}.cost-{cost_version}.dgbench-{__version__}"


__all__ = ["Executor", "LocalPool", "RunSpec", "TrialOutput", "benchmark_version", "resolved", "run", "run_in_worker", "run_trial"]
