"""An exponential moving average of a model's weights: the weights a run validates and keeps.

Batches of four give noisy steps; the average over the last few hundred of them sits nearer the
bottom of the valley than the last step does. The decay ramps up from (1 + n) / (10 + n) after n
updates, so the early epochs' averages do not drag along the random initialisation.
"""

from __future__ import annotations

import copy

import torch


class WeightAverage:
    """An eval copy of ``model`` whose floating-point weights and buffers (batch-norm statistics
    included) follow the model's by ``average <- decay * average + (1 - decay) * weights`` after
    each optimiser step; integer buffers (batch-norm's counts) are copied."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay, self.updates = decay, 0
        self.model = copy.deepcopy(model).requires_grad_(False).eval()

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        decay = min(self.decay, (1 + self.updates) / (10 + self.updates))
        mine, theirs = self.model.state_dict(), model.state_dict()
        floats = [k for k, v in mine.items() if v.is_floating_point()]
        torch._foreach_lerp_([mine[k] for k in floats], [theirs[k] for k in floats], 1.0 - decay)
        for key, value in mine.items():
            if not value.is_floating_point():
                value.copy_(theirs[key])
