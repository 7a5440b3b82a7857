"""The learned pose predictor's network in torch (the paper's): a fully connected encoder from the
history to a 128-d feature, the horizon appended, a fully connected head to the pose.

Defined once, below training and calibration, which both need it: `dgbench.learning.predictor_train`
trains it and exports its weights for the numpy forward pass of `.learned_predictor` (what
episodes run; a test holds the two equal), and `dgbench.calibration.reference` times it as the
paper's system called it. Needs torch; nothing that an episode imports imports this module.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .learned_predictor import FEATURE_DIM, HORIZON_UNIT, N_INPUTS, MLPWeights


class PosePredictorNet(nn.Module):
    """Encoder (history -> 128-d feature) and head (feature + horizon -> pose), SiLU between."""

    def __init__(self, hidden: int = 128):
        super().__init__()
        self.encoder = nn.Sequential(nn.Linear(N_INPUTS, hidden), nn.SiLU(), nn.Linear(hidden, FEATURE_DIM), nn.SiLU())
        self.head = nn.Sequential(nn.Linear(FEATURE_DIM + 1, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(),
                                  nn.Linear(hidden, 3))

    def forward(self, x: torch.Tensor, horizon: torch.Tensor) -> torch.Tensor:
        """(B, N_INPUTS), (B, K) s -> (B, K, 3): the encoder once per history, the head per horizon."""
        f = self.encoder(x)
        B, K = horizon.shape
        z = torch.cat([f[:, None, :].expand(B, K, FEATURE_DIM), (horizon / HORIZON_UNIT)[..., None]], dim=-1)
        return self.head(z)

    def to_weights(self, meta: dict) -> MLPWeights:
        def layers(seq):
            return tuple((m.weight.detach().cpu().numpy().astype(np.float32).copy(), m.bias.detach().cpu().numpy().astype(np.float32).copy())
                         for m in seq if isinstance(m, nn.Linear))

        return MLPWeights(layers(self.encoder), layers(self.head), meta)

    @classmethod
    def from_weights(cls, w: MLPWeights) -> "PosePredictorNet":
        net = cls(hidden=w.encoder[0][0].shape[0])
        linears = [m for m in list(net.encoder) + list(net.head) if isinstance(m, nn.Linear)]
        for m, (wt, b) in zip(linears, w.encoder + w.head):
            m.weight.data = torch.from_numpy(wt.copy())
            m.bias.data = torch.from_numpy(b.copy())
        return net
