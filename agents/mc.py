"""The learned meta-controller, MC(T+L), and its ablations MC(T) and MC(L) (paper, Sec. "Baselines").

A checkpoint is the file `dgbench train mc` writes (``checkpoint.zip``: stable-baselines3's
zip with a ``dgbench_mc.json`` record of the variant and the fixed value, and the actor alone
as a plain state dict, ``actor.pt``). Agents import only the agent API, numpy and torch; these
also read that checkpoint, the one format they share with the training that writes it: its
record (`dgbench.learning.mc_record`, no torch) and its network, `dgbench.learning.actor.Actor`,
the one the training's policy is built from (the tests check both give the same means). The action is deterministic: the policy mean, clipped to the action space; the
uncontrolled parameter of MC(T)/MC(L) is the fixed value it was trained with. CPU only.

Default checkpoint: the package's ``data/mc/<variant>.zip`` (shipped for all three variants;
`dgbench list-agents` shows each one's record); ``--param checkpoint=PATH`` loads another, e.g. a
training run's ``checkpoint.zip``. A missing default file makes the agent refuse to start,
naming the file and the command that trains one.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from dgbench.api import ACTION_HIGH, ACTION_LOW, Agent, MetaParams, Observation
from dgbench.learning.mc_record import RECORD_NAME, shipped_path

NAMES = ("look_ahead", "time_budget")


def default_checkpoint(variant: str) -> Path:
    return shipped_path(variant)


def _torch():
    """torch, which the meta-controllers need and a plain install leaves out (``pip install 'dgbench[learning]'``)."""
    try:
        import torch
    except ImportError:
        raise ValueError("the meta-controller agents need torch: pip install 'dgbench[learning]'") from None
    return torch


def load_actor(path: str | Path, variant: str) -> tuple[object, dict]:
    """The actor and the dgbench record of a `dgbench train mc` checkpoint; ValueError naming what is wrong."""
    torch = _torch()
    path = Path(path)
    if not path.exists():
        raise ValueError(f"mc_{variant}: no checkpoint at {path}. Train one with "
                         f"`dgbench train mc --variant {variant} --episodes N`, then pass "
                         f"--param checkpoint=results/training/mc_{variant}/seed_0/checkpoint.zip")
    from dgbench.learning.actor import ACTOR_FILE, Actor

    try:
        with zipfile.ZipFile(path) as z:
            meta = json.loads(z.read(RECORD_NAME))
            state = torch.load(io.BytesIO(z.read(ACTOR_FILE)), map_location="cpu", weights_only=True)
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, RuntimeError) as e:
        raise ValueError(f"{path}: not a dgbench meta-controller checkpoint ({e})") from None
    if meta.get("variant") != variant:
        raise ValueError(f"{path} is a mc_{meta.get('variant')} checkpoint; this agent is mc_{variant}")
    actor = Actor(len(meta["controls"]))
    try:
        actor.load_state_dict(state)
    except RuntimeError as e:
        raise ValueError(f"{path}: the actor's weights do not fit the meta-controller's layers ({e})") from None
    return actor.eval(), meta


class MetaControllerAgent(Agent):
    """The learned meta-controller of one variant (``tl``, ``t`` or ``l``); see the module docstring."""

    name = "mc_tl"
    variant = "tl"

    def __init__(self, checkpoint: str | None = None) -> None:
        self._torch = _torch()
        self.checkpoint = str(checkpoint) if checkpoint else str(default_checkpoint(self.variant))
        self._actor, meta = load_actor(self.checkpoint, self.variant)
        self._controls = [NAMES.index(c) for c in meta["controls"]]
        self._full = np.array([meta["fixed"].get(n, np.nan) for n in NAMES], np.float64)
        self._low, self._high = np.asarray(ACTION_LOW, np.float64), np.asarray(ACTION_HIGH, np.float64)
        if not all(np.isfinite(self._full[i]) for i in range(2) if i not in self._controls):
            raise ValueError(f"{self.checkpoint}: mc_{self.variant} checkpoint without its fixed value")

    def act(self, obs: Observation) -> MetaParams:
        torch = self._torch
        with torch.no_grad():
            mean = self._actor(torch.as_tensor(obs.flat(), dtype=torch.float32)).numpy().reshape(-1)
        a = self._full.copy()
        a[self._controls] = mean
        a = np.clip(a, self._low, self._high)
        return MetaParams(float(a[0]), float(a[1]))


def _reads(cls) -> str:
    path = default_checkpoint(cls.variant)
    return f"dgbench/data/mc/{path.name}" + ("" if path.exists() else " (not shipped yet)")


MetaControllerAgent.reads = classmethod(_reads)


class MCTAgent(MetaControllerAgent):
    """MC(T): the time budget learned, the look-ahead fixed."""

    name = "mc_t"
    variant = "t"


class MCLAgent(MetaControllerAgent):
    """MC(L): the look-ahead learned, the time budget fixed."""

    name = "mc_l"
    variant = "l"


class MCTLAgent(MetaControllerAgent):
    """MC(T+L): both learned (the paper's meta-controller)."""

    name = "mc_tl"
    variant = "tl"
