"""Decoders that read a fused 1-channel probability volume (Pix2Vox's): as it is, or refined.

recon's models give logits, so every loss applies unchanged. A probability becomes a logit after a
clamp to [1e-6, 1 - 1e-6] in float32 (|logit| <= 13.8, finite under float16 autocast too). The clamp
lets the gradient through unchanged, so a confidently wrong voxel still learns, as it does under the
paper's BCE on probabilities; the gradient reaching any pre-sigmoid activation stays below about 1,
because a probability's own slope is at most its distance from 0 or 1.
"""

from __future__ import annotations

from typing import Literal, Optional

import torch
from pydantic import Field
from torch import nn

from recon.core import BuildContext, Conv3d, Decoder, Params, PipelineError, hookimpl

EPS = 1e-6
_BOTTLENECK = 4  # the refiner's side at its fully connected layers (the paper's 4^3 x 128 at 32^3)


def probability_logits(p: torch.Tensor) -> torch.Tensor:
    p = p.float()
    clamped = p + (p.clamp(EPS, 1 - EPS) - p).detach()  # forward: the clamp; backward: the identity
    return torch.logit(clamped)


def _output_resolution(name: str, resolution: Optional[int], ctx: BuildContext) -> int:
    resolution = resolution or ctx.resolution
    given = ctx.input
    if given.channels != 1 or given.size[0] != resolution:
        raise PipelineError(
            f"decoder {name!r} reads a 1-channel probability volume at the output resolution {resolution}, "
            f"but its fuser gives {given.describe()}; use a fuser such as context_aware at that resolution"
        )
    return resolution


class ResolutionParams(Params):
    resolution: Optional[Literal[16, 32, 64, 128]] = Field(None, description="output grid; default: data.resolution")


class LogitDecoder(Decoder):
    name = "logit"
    summary = "a 1-channel probability volume as logits (clamped to [1e-6, 1-1e-6]); Pix2Vox-F; no parameters"
    Params = ResolutionParams
    takes = frozenset({"volume"})

    def __init__(self, params: ResolutionParams, ctx: BuildContext):
        super().__init__()
        self.resolution = _output_resolution(self.name, params.resolution, ctx)

    def forward(self, fused: torch.Tensor) -> torch.Tensor:
        return probability_logits(fused.squeeze(1))


class RefinerParams(ResolutionParams):
    hidden: int = Field(2048, ge=1, description="width of the fully connected bottleneck")
    negative_slope: float = Field(0.2, ge=0, description="of the encoder's LeakyReLUs")


def _widths(resolution: int) -> list[int]:
    """Channels per encoder stage: doubling up to 128 at the 4^3 bottleneck, so 32^3 gives the paper's
    32, 64, 128 and 64^3 adds a 16-channel stage in front (the bottleneck, FC included, is the paper's)."""
    stages = (resolution // _BOTTLENECK).bit_length() - 1
    return [128 >> i for i in reversed(range(stages))]


class RefinerDecoder(Decoder):
    name = "refiner"
    summary = "Pix2Vox-A's refiner: 3D conv encoder, FC 8192->2048->8192, transposed convs with skip additions"
    Params = RefinerParams
    takes = frozenset({"volume"})

    def __init__(self, params: RefinerParams, ctx: BuildContext):
        super().__init__()
        self.resolution = _output_resolution(self.name, params.resolution, ctx)
        widths = _widths(self.resolution)
        slope = params.negative_slope
        # k4 with padding 2 gives side + 1, which the pool halves back to side / 2.
        self.down = nn.ModuleList(
            nn.Sequential(Conv3d(cin, cout, 4, padding=2), nn.BatchNorm3d(cout), nn.LeakyReLU(slope), nn.MaxPool3d(2))
            for cin, cout in zip([1] + widths, widths)
        )
        flat = widths[-1] * _BOTTLENECK**3
        self.fc = nn.Sequential(nn.Linear(flat, params.hidden), nn.ReLU(), nn.Linear(params.hidden, flat), nn.ReLU())
        self.up = nn.ModuleList(
            nn.Sequential(
                nn.ConvTranspose3d(cin, cout, 4, stride=2, padding=1, bias=False), nn.BatchNorm3d(cout), nn.ReLU()
            )
            for cin, cout in zip(widths[:0:-1], widths[-2::-1])
        )
        self.out = nn.Sequential(nn.ConvTranspose3d(widths[0], 1, 4, stride=2, padding=1, bias=False), nn.Sigmoid())

    def forward(self, fused: torch.Tensor) -> torch.Tensor:
        skips, x = [], fused
        for block in self.down:
            x = block(x)
            skips.append(x)
        x = x + self.fc(x.flatten(1)).view_as(x)
        for block, skip in zip(self.up, reversed(skips[:-1])):
            x = skip + block(x)
        # The last skip is the input itself; the paper averages it with the refined volume, so the
        # refiner learns a correction and the result stays a probability.
        return probability_logits((fused + self.out(x)).squeeze(1) / 2)


@hookimpl
def recon_stages():
    return [LogitDecoder, RefinerDecoder]
