"""The meta-controller's actor network, defined once (paper, Sec. "Training"): an LSTM of hidden
size 64 over the 5 stacked iterations (oldest first), FC 64 + tanh on its last output, and the
mean layer of the action distribution.

Training builds its policy from `LstmFc` and exports an `Actor`'s plain state dict
(``actor.pt`` inside a checkpoint, `dgbench.learning.ppo.actor_state`); the ``mc_*`` agents load
exactly that, and so import this module and `dgbench.learning.mc_record` (the checkpoint's
record), the only ones of dgbench beside its agent API that they may (pyproject's import
contract). Needs torch (``pip install 'dgbench[learning]'``).
"""

from __future__ import annotations

import torch
from torch import nn

from ..api.observation import HISTORY, OBS_DIM

HIDDEN = 64  # LSTM hidden size and the FC layer after it (paper)
ACTOR_FILE = "actor.pt"  # the exported actor's member in a checkpoint zip


class LstmFc(nn.Module):
    """An LSTM (hidden 64) over the 5 stacked iterations, then FC 64 + tanh on its last output."""

    def __init__(self, hidden: int = HIDDEN):
        super().__init__()
        self.lstm = nn.LSTM(OBS_DIM, hidden, batch_first=True)
        self.fc = nn.Sequential(nn.Linear(hidden, hidden), nn.Tanh())

    def forward(self, flat: torch.Tensor) -> torch.Tensor:
        out, _ = self.lstm(flat.reshape(-1, HISTORY, OBS_DIM))
        return self.fc(out[:, -1])


class Actor(nn.Module):
    """`LstmFc` and the mean layer: the policy's deterministic action, before clipping."""

    def __init__(self, n_out: int, hidden: int = HIDDEN):
        super().__init__()
        self.body = LstmFc(hidden)
        self.mean = nn.Linear(hidden, n_out)

    def forward(self, flat: torch.Tensor) -> torch.Tensor:
        return self.mean(self.body(flat))
