"""Pix2Vox's per-view encoder-decoder (Xie et al., ICCV 2019): each view on its own becomes a coarse
occupancy volume and the features it was decoded from, for a fuser that weighs the views per voxel.

VGG16-bn's first 27 layers and a small 2D head give a map that is read as a 2^3 volume (A: 256 x 8^2
-> 2048 x 2^3; F: 128 x 4^2 -> 256 x 2^3); 3D transposed convolutions (k4, s2, p1) double it to R^3.
Output ``[B, V, 9, R, R, R]``: channels 0-7 are the last decoder stage's features and channel 8 (the
last, the paper's concatenation order) is the coarse volume, a probability (Sigmoid).
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple, Optional

import torch
import torch.nn.functional as F
import torchvision
from pydantic import Field
from torch import nn

from recon.core import (
    BuildContext,
    CheckpointError,
    Encoder,
    FeatureSpec,
    Params,
    hookimpl,
    load_into,
    torchvision_weights,
)

_VGG_LAYERS = 27  # vgg16_bn.features[:27]: through conv4_1's ReLU, 512 channels at 1/8 of the input
_PAPER_SIZE = 224  # the head's unpadded convolutions and pools are sized for this input


class _Variant(NamedTuple):
    before: tuple[tuple[int, int], ...]  # (out_channels, kernel) of the head's convolutions before its pool
    pool: int  # the paper's max-pool kernel
    after: tuple[tuple[int, int], ...]  # and after it
    side: int  # of the head's square output map, read as (C * side^2 / 8) x 2^3
    decoder: tuple[int, ...]  # transposed-convolution widths at 32^3 (the paper)


_VARIANTS = {
    "A": _Variant(((512, 3), (512, 3)), 3, ((256, 1),), 8, (512, 128, 32, 8)),
    "F": _Variant(((512, 1), (256, 3)), 4, ((128, 3),), 4, (128, 64, 32, 8)),
}


class Pix2VoxParams(Params):
    variant: Literal["A", "F"] = Field("A", description="Pix2Vox-A (accurate) or Pix2Vox-F (fast) widths")
    resolution: Optional[Literal[16, 32, 64, 128]] = Field(None, description="per-view grid; default: data.resolution")
    weights: str = Field(
        "IMAGENET1K_V1", description="none, IMAGENET1K_V1 (from the torch cache) or a vgg16_bn state-dict path"
    )
    # A plain default, not "when pretrained": a checkpoint is rebuilt with weights=none, and must
    # come back with the same parameters trainable.
    freeze: bool = Field(True, description="keep the VGG16-bn layers fixed (the paper); false to train them from none")


class _MaxPoolTo(nn.Module):
    """The paper's max pool where it gives the map side the 2^3 reshape needs, else adaptive max pooling to it.

    At 224 px the two agree; other input sizes (64 px views on a CPU) then still reach the paper's map.
    """

    def __init__(self, kernel: int, side: int):
        super().__init__()
        self.kernel, self.side = kernel, side

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-2] // self.kernel == self.side == x.shape[-1] // self.kernel:
            return F.max_pool2d(x, self.kernel)
        return F.adaptive_max_pool2d(x, self.side)

    def extra_repr(self) -> str:
        return f"kernel={self.kernel}, side={self.side}"


def _convs(cin: int, convs: tuple[tuple[int, int], ...], padded: bool) -> list[nn.Module]:
    layers: list[nn.Module] = []
    for cout, k in convs:
        layers += [nn.Conv2d(cin, cout, k, padding=k // 2 if padded else 0), nn.BatchNorm2d(cout), nn.ELU()]
        cin = cout
    return layers


def _head(variant: _Variant, padded: bool) -> nn.Sequential:
    """Conv2d + BN + ELU blocks around the pool, whose side is what the convolutions after it need."""
    shrink = 0 if padded else sum(k - 1 for _, k in variant.after)
    return nn.Sequential(
        *_convs(512, variant.before, padded),
        _MaxPoolTo(variant.pool, variant.side + shrink),
        *_convs(variant.before[-1][0], variant.after, padded),
    )


def _decoder_widths(paper: tuple[int, ...], stages: int) -> tuple[int, ...]:
    """The paper's widths at 32^3 (4 stages); a finer grid adds 16-channel stages before the last, a coarser
    drops middle ones, so the raw features keep the paper's 8 channels."""
    return paper[: min(stages, 4) - 1] + (16,) * max(0, stages - 4) + paper[-1:]


def _up(cin: int, cout: int) -> list[nn.Module]:
    return [nn.ConvTranspose3d(cin, cout, 4, stride=2, padding=1, bias=False), nn.BatchNorm3d(cout), nn.ReLU()]


class Pix2VoxEncoder(Encoder):
    name = "pix2vox"
    summary = "Pix2Vox-A/F: VGG16-bn + 3D decoder per view; 8 features + coarse volume (last channel) at R^3"
    Params = Pix2VoxParams

    def __init__(self, params: Pix2VoxParams, ctx: BuildContext):
        super().__init__()
        variant = _VARIANTS[params.variant]
        self.resolution = params.resolution or ctx.resolution
        self.vgg = _vgg_layers()
        _load_weights(self.vgg, params.weights)
        if params.freeze:
            self.vgg.requires_grad_(False)
        # Below the paper's input the 3x3 convolutions pad, so small maps are not shrunk to nothing;
        # the parameters are the same either way, so weights move between sizes.
        self.head = _head(variant, padded=ctx.image_size < _PAPER_SIZE)
        self.start = variant.after[-1][0] * variant.side**2 // 8
        widths = _decoder_widths(variant.decoder, int(math.log2(self.resolution // 2)))
        blocks: list[nn.Module] = []
        for cin, cout in zip((self.start,) + widths[:-1], widths):
            blocks += _up(cin, cout)
        self.decoder = nn.Sequential(*blocks)
        self.to_volume = nn.Sequential(nn.ConvTranspose3d(widths[-1], 1, 1, bias=False), nn.Sigmoid())
        self.out_spec = FeatureSpec("volumetric", widths[-1] + 1, (self.resolution,))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b, v = images.shape[:2]
        # All views in one batch (shared weights); batch norm then sees B * V samples, not B per view.
        maps = self.head(self.vgg(images.flatten(0, 1)))
        features = self.decoder(maps.reshape(b * v, self.start, 2, 2, 2))
        volumes = torch.cat([features, self.to_volume(features)], dim=1)
        return volumes.unflatten(0, (b, v))


def _vgg_layers() -> nn.Sequential:
    # vgg16_bn() would also build (and initialise) the 120M-parameter classifier, about 2 s, only to drop it.
    features = torchvision.models.vgg.make_layers(torchvision.models.vgg.cfgs["D"], batch_norm=True)
    return features[:_VGG_LAYERS]


def _load_weights(vgg: nn.Sequential, weights: str) -> None:
    """Load VGG16-bn weights (torchvision's layout) into the kept layers."""
    what = "encoder 'pix2vox' (VGG16-bn)"
    no_weights = "--set model.encoder.params.weights=none --set model.encoder.params.freeze=false"
    found = torchvision_weights("vgg16_bn", weights, what, random_init=no_weights)
    if found is None:
        return
    state, path = found
    kept = {
        key.removeprefix("features."): value
        for key, value in state.items()
        if key.startswith("features.") and int(key.split(".")[1]) < _VGG_LAYERS
    }
    if not kept:
        raise CheckpointError(f"{what}: {path} holds no 'features.N' keys of a torchvision vgg16_bn state dict")
    load_into(vgg, kept, what, str(path))


@hookimpl
def recon_stages():
    return [Pix2VoxEncoder]
