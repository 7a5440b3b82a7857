"""The meta-controller's PPO (paper, Sec. "Training"): LSTM actor and critic, a scheduled std.

What is taken from stable-baselines3 and why. `stable_baselines3.PPO` supplies the algorithm
(rollouts, GAE, the clipped surrogate, checkpoint files), which we do not want to re-derive.
Its `ActorCriticPolicy` is kept whole except for its ``mlp_extractor``: `LstmExtractor` holds
two *separate* networks over the observation reshaped to (HISTORY, OBS_DIM) = (5, 113), each
an LSTM of hidden size 64 over the 5 iterations (oldest first) whose last output goes through
one fully connected layer of 64 (tanh). SB3's own ``action_net`` (64 -> 2 means, or 1 for the
MC(T)/MC(L) ablations) and ``value_net`` (64 -> 1) are the output layers. The features
extractor is SB3's flatten, an identity on the flat (565,) observation.

The standard deviation is not learned: the paper schedules it, 1 falling by 0.05 every 5,000
finished episodes to 0.05, then constant (`std_at`). `McPolicy` freezes SB3's ``log_std``
(no gradient) and `StdSchedule`, a callback, writes log(std) into it as episodes finish.
The same std is used for both action dimensions, in seconds (the actions are not rescaled).

Choices the paper does not state (`PPO_DEFAULTS`): learning rate 3e-4, 512 steps per worker
per rollout, minibatches of 64, 10 epochs, clip range 0.2, GAE lambda 0.95, no entropy bonus
(the std is fixed, so the entropy term would be a constant), value coefficient 0.5, gradient
norm 0.5 (SB3's and CleanRL's defaults). No observation normalisation: the features are
metres, radians, seconds and unit quaternions, all of order 1, and running statistics would
have to ship with every checkpoint and agent. Where the action means start (``mean_init``) is
not stated either: by default at the centre of the action box (4 s, 2 s), not at 0, so that
early exploration covers the box rather than its corner; `dgbench train mc` starts them at the
grid search's tuned pair unless told otherwise (``--init-mean``, see `mc_train`). The output
layer's weights start near zero (SB3's gain 0.01), so the first policy acts at its bias, the
same pair in every state. Actions outside the box are clipped by SB3 before they reach the
environment.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from .actor import HIDDEN, Actor, LstmFc

GAMMA = 0.95  # paper
STD_START, STD_STEP, STD_END, STD_EVERY = 1.0, 0.05, 0.05, 5000  # paper: -0.05 per 5,000 episodes
PPO_DEFAULTS = dict(learning_rate=3e-4, n_steps=512, batch_size=64, n_epochs=10, clip_range=0.2,
                    gae_lambda=0.95, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5)


def std_at(episodes: int, every: int = STD_EVERY) -> float:
    """The scheduled std after `episodes` finished episodes: 1, 0.95 from 5,000, ..., 0.05 from 95,000 on
    (the paper's; ``every`` episodes per 0.05 step compresses it for a shorter training budget)."""
    if episodes < 0:
        raise ValueError(f"std_at: episodes must be >= 0, got {episodes}")
    if every < 1:
        raise ValueError(f"std_at: every must be >= 1 episode, got {every}")
    steps = episodes // every
    return max(STD_END, round(STD_START - STD_STEP * steps, 10))


class LstmExtractor(nn.Module):
    """SB3's ``mlp_extractor`` slot: separate actor and critic `LstmFc` networks (nothing shared)."""

    def __init__(self, hidden: int = HIDDEN):
        super().__init__()
        self.actor, self.critic = LstmFc(hidden), LstmFc(hidden)
        self.latent_dim_pi = self.latent_dim_vf = hidden

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.actor(features), self.critic(features)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        return self.actor(features)

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        return self.critic(features)


def actor_state(policy: "McPolicy") -> dict:
    """The policy's actor as a plain `dgbench.learning.actor.Actor` state dict (what the agents load)."""
    actor = Actor(policy.action_net.out_features)
    actor.body.load_state_dict(policy.mlp_extractor.actor.state_dict())
    actor.mean.load_state_dict(policy.action_net.state_dict())
    return {k: v.detach().clone() for k, v in actor.state_dict().items()}


class McPolicy(ActorCriticPolicy):
    """`ActorCriticPolicy` with the `LstmExtractor`, a frozen (scheduled) std, means starting mid-box."""

    def __init__(self, *args, mean_init=None, **kwargs):
        kwargs.setdefault("log_std_init", math.log(STD_START))
        super().__init__(*args, **kwargs)
        self.log_std.requires_grad_(False)
        low, high = self.action_space.low, self.action_space.high
        start = (low + high) / 2 if mean_init is None else np.asarray(mean_init, np.float32).reshape(low.shape)
        if not ((low <= start) & (start <= high)).all():
            raise ValueError(f"McPolicy: mean_init {start.tolist()} is outside the action box [{low.tolist()}, {high.tolist()}]")
        with torch.no_grad():
            self.action_net.bias.copy_(torch.as_tensor(start, dtype=torch.float32))

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = LstmExtractor()

    def set_std(self, std: float) -> None:
        """Every action dimension's std, in action units (seconds)."""
        if not std > 0:
            raise ValueError(f"set_std: std must be > 0, got {std}")
        with torch.no_grad():
            self.log_std.fill_(math.log(std))

    @property
    def std(self) -> float:
        return float(torch.exp(self.log_std[0]))


class StdSchedule(BaseCallback):
    """Sets the policy's std from the number of finished episodes (`std_at`) at every step.

    ``episodes`` starts at the count already finished (a resumed run) and counts the ``dones``
    SB3 reports; the training driver reads it for its log.
    """

    def __init__(self, episodes: int = 0, every: int = STD_EVERY):
        super().__init__()
        self.episodes = int(episodes)
        self.every = int(every)

    def _on_training_start(self) -> None:
        self.model.policy.set_std(std_at(self.episodes, self.every))

    def _on_step(self) -> bool:
        self.episodes += int(np.sum(self.locals["dones"]))
        self.model.policy.set_std(std_at(self.episodes, self.every))
        return True


def build_ppo(env, seed: int, mean_init=None, **overrides):
    """A fresh PPO on `env` (a VecEnv) with `McPolicy`, the paper's gamma and `PPO_DEFAULTS`;
    ``mean_init``: where the action means start (one value per action; None: the box's centre)."""
    from stable_baselines3 import PPO

    kwargs = {**PPO_DEFAULTS, **overrides}
    if mean_init is not None:
        kwargs["policy_kwargs"] = {"mean_init": [float(x) for x in mean_init]}
    return without_sb3_log(PPO(McPolicy, env, gamma=GAMMA, seed=seed, device="cpu", verbose=0, **kwargs))


def without_sb3_log(model):
    """`model` with a logger that writes nothing: SB3's default one makes an empty SB3-<time>
    folder in the temporary folder at every learn() (dgbench's training keeps its own log)."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))
    return model
