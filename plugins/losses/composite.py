"""A weighted sum of other registered losses, declared in the pipeline file."""

from __future__ import annotations

from typing import Any

import torch
from pydantic import Field
from torch import nn

from recon.core import BuildContext, Loss, Params, build_stage, hookimpl


class Term(Params):
    type: str
    weight: float = Field(1.0, ge=0)
    params: dict[str, Any] = Field(default_factory=dict)


class CompositeParams(Params):
    terms: list[Term] = Field(
        default_factory=lambda: [
            Term(type="bce", weight=0.3), Term(type="dice", weight=0.3),
            Term(type="focal", weight=0.2), Term(type="iou", weight=0.2),
        ],
        min_length=1,
    )


class CompositeLoss(Loss):
    name = "composite"
    summary = "weighted sum of registered losses (the paper: 0.3 bce + 0.3 dice + 0.2 focal + 0.2 iou)"
    Params = CompositeParams

    @classmethod
    def nested_stages(cls, params: dict[str, Any]):
        return [(("terms", i), "loss") for i in range(len(params["terms"]))]

    def __init__(self, params: CompositeParams, ctx: BuildContext):
        super().__init__()
        self.weights = [t.weight for t in params.terms]
        self.terms = nn.ModuleList(build_stage("loss", {"type": t.type, "params": t.params}, ctx) for t in params.terms)
        names = [t.type for t in params.terms]
        self.labels = [n if names.count(n) == 1 else f"{n}{i}" for i, n in enumerate(names)]

    def breakdown(self, logits: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        values = [term(logits, target) for term in self.terms]
        total = sum(w * v for w, v in zip(self.weights, values))
        return total, {label: v.detach() for label, v in zip(self.labels, values)}

    def forward(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return self.breakdown(logits, target)[0]


@hookimpl
def recon_stages():
    return [CompositeLoss]
