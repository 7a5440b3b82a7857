"""Which of the sandbox's mechanisms a run had, and whether that makes it fully confined.

The agent's process reports what took effect (`isolation.host.AgentProcess.enforced` and
``.skipped``). Each entry begins with its mechanism's short name (``namespace:pid``,
``cgroup:memory``, ``landlock:tcp``...), optionally followed by ``:`` or a space and detail;
`mechanisms` reads the names (and knows the descriptive texts of dgbench 0.3's confine.py).
A run is *fully confined* when every mechanism of `REQUIRED` was enforced: one skipped, or
never reported, is missing. ``dgbench run`` refuses a sandboxed run with a mechanism missing
unless ``--allow-unconfined`` names it (`check`); what a run had is stored in its run.json
(`Sandbox`, `results.store.RunMeta`), in its score row and marked on the leaderboard.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace

# What a fully confined run needs (issue 32, docs/sandbox.md): the container's namespaces, its network's
# interfaces down and its capped scratch, the cgroup limits of the agent's whole tree, then the in-process
# layer (no_new_privs, no capabilities, Landlock). Names as the host and the agent's process report them.
# Others reported (die_with_parent, rlimits, rlimit:nproc, which root ignores, namespace:uts, output-cap...)
# are recorded, not required.
REQUIRED = (
    "namespace:user", "namespace:pid", "namespace:net", "namespace:ipc", "namespace:mount", "loopback-down",
    "tmpfs-scratch", "cgroup:memory", "cgroup:pids", "cgroup:cpuacct", "seccomp:unix-sockets",
    "no_new_privs", "capabilities", "landlock:fs", "landlock:tcp", "landlock:scope",
)
ALL = "all"  # --allow-unconfined all: every mechanism may be missing
IN_PROCESS = "sandbox"  # the one name skipped by a run whose agent runs in the episode's process (--agent-process none)
_NAME = re.compile(r"[a-z][a-z0-9_-]*(?::[a-z0-9_-]+)*")
_LANDLOCK = ("landlock:fs", "landlock:tcp", "landlock:scope")


def mechanisms(entry: str) -> list[str]:
    """The mechanism names one reported entry stands for ([] for an entry that names none)."""
    text = entry.strip()
    # The descriptions of dgbench 0.3's confine.py, before its entries began with their names.
    if text.startswith("own session"):
        return ["session"]
    if text.endswith("(rlimits)"):
        return ["rlimits"]
    if text == "no capabilities":
        return ["capabilities"]
    if text.startswith("writes only beneath"):
        return ["landlock:fs"] + ["landlock:tcp"] * ("no TCP" in text) + ["landlock:scope"] * ("no signals" in text)
    if text.startswith("Landlock"):  # "Landlock unavailable (...)", "Landlock ruleset: ...", "Landlock: ..."
        return list(_LANDLOCK)
    head = text.split(None, 1)[0].rstrip(":;,") if text else ""
    if head == "landlock":
        return list(_LANDLOCK)
    return [head] if _NAME.fullmatch(head) else []


def names(entries: Iterable[str]) -> list[str]:
    """The mechanism names of reported entries, each once, in the order reported."""
    out: list[str] = []
    for entry in entries:
        out += [n for n in mechanisms(str(entry)) if n not in out]
    return out


@dataclass(frozen=True)
class Sandbox:
    """What confined one run's agent: the mechanism names enforced and skipped, and whether that
    is full confinement (None: not known, e.g. part of the run was made before dgbench recorded it).
    ``skipped`` holds every required mechanism not enforced, reported or not."""

    enforced: tuple[str, ...]
    skipped: tuple[str, ...]
    confined: bool | None
    details: tuple[str, ...] = field(default=(), compare=False)  # the skipped entries' own text (why): said, not stored

    @classmethod
    def of(cls, enforced: Iterable[str], skipped: Iterable[str], reasons: Mapping[str, str] | None = None) -> Sandbox:
        """From an agent process's report (`AgentProcess.enforced`, ``.skipped`` and, if it has them,
        ``.reasons``: skipped name -> why)."""
        skipped, enforced = list(skipped), list(enforced)
        why = [f"{n}: {reasons[n]}" for n in skipped if reasons and reasons.get(n)]
        off = names(skipped)
        on = [n for n in names(enforced) if n not in off]  # reported both ways (e.g. in part): skipped
        if any(str(e).startswith("own session") for e in enforced) and "no_new_privs" not in off:
            on.insert(2, "no_new_privs")  # 0.3's confine.py said only when it failed, and did before Landlock
        off = list(dict.fromkeys(n for n in off + list(REQUIRED) if n not in on))
        missing = [n for n in REQUIRED if n not in on]
        return cls(tuple(on), tuple(off), not missing, tuple(why) if why else tuple(str(s) for s in skipped))

    @classmethod
    def in_process(cls) -> Sandbox:
        return cls((), (IN_PROCESS,), False)

    @classmethod
    def unknown(cls) -> Sandbox:
        """Trials stored by a run that recorded nothing of its sandbox (made before dgbench did)."""
        return cls((), (), None)

    @classmethod
    def of_meta(cls, meta) -> Sandbox | None:
        """What a stored run.json says (None for a run that recorded nothing)."""
        if meta is None or meta.confinement_enforced is None:
            return None
        return cls(tuple(meta.confinement_enforced), tuple(meta.confinement_skipped or ()), meta.confined)

    @property
    def missing(self) -> list[str]:
        """The required mechanisms not enforced (all of them for an in-process run)."""
        if IN_PROCESS in self.skipped:
            return [IN_PROCESS]
        return [n for n in REQUIRED if n not in self.enforced]

    def merged(self, other: Sandbox | None) -> Sandbox:
        """One record for a run whose trials ran under both: enforced only what both enforced,
        skipped what either skipped, confined only if both were (unknown if either is)."""
        if other is None or other == self:
            return self
        confined = False if False in (self.confined, other.confined) else None if None in (self.confined, other.confined) else True
        details = tuple(dict.fromkeys(self.details + other.details))
        if Sandbox.unknown() in (self, other):  # what the recorded part had, its whole unknown
            return replace(other if self == Sandbox.unknown() else self, confined=confined, details=details)
        return Sandbox(tuple(n for n in self.enforced if n in other.enforced),
                       tuple(dict.fromkeys(self.skipped + other.skipped)), confined, details)

    def line(self) -> str:
        """The start-up line: ``sandbox: enforced ...; skipped ...``."""
        if IN_PROCESS in self.skipped:
            return "sandbox: none (--agent-process none): the agent runs in the episode's process, not confined"
        why = [d for d in self.details if d and d not in self.skipped]
        skipped = ", ".join(self.skipped) or "nothing"
        return (f"sandbox: enforced {', '.join(self.enforced) or 'nothing'}; skipped {skipped}"
                + (f" ({'; '.join(why)})" if why else ""))


class UnconfinedError(RuntimeError):
    """A sandboxed run would go without mechanisms the user did not give up (``--allow-unconfined``)."""


def parse_allowed(text: str | None) -> frozenset[str]:
    """``--allow-unconfined`` text (``all`` or comma-separated names of `REQUIRED`) as a set;
    ValueError naming an unknown name."""
    if not text:
        return frozenset()
    items = [t.strip() for t in text.split(",") if t.strip()]
    if ALL in items:
        return frozenset(REQUIRED)
    unknown = [t for t in items if t not in REQUIRED]
    if unknown:
        raise ValueError(f"--allow-unconfined: unknown mechanism(s) {', '.join(unknown)}; one or more of "
                         f"{', '.join(REQUIRED)} (comma-separated), or {ALL}")
    return frozenset(items)


def check(sandbox: Sandbox, allowed: Iterable[str]) -> None:
    """UnconfinedError naming the missing mechanisms and the flag, unless each is ``allowed``."""
    if IN_PROCESS in sandbox.skipped:  # --agent-process none is its own explicit choice
        return
    allowed = set(allowed)
    refused = [n for n in sandbox.missing if n not in allowed]
    if not refused:
        return
    why = [d for d in sandbox.details if d]
    raise UnconfinedError(
        f"the sandbox could not apply {', '.join(refused)} here" + (f" (reported: {'; '.join(why)})" if why else "")
        + ": refusing to run the agent not fully confined. To run without them anyway, recorded as not confined "
        f"in run.json, the scores and the leaderboard: --allow-unconfined {','.join(refused)} (or {ALL}); "
        "see docs/sandbox.md")
