"""torchvision ResNets as view encoders: pooled 2048-d vectors (the paper) or a stage's feature map."""

from __future__ import annotations

from typing import Literal

import torch
import torchvision
from pydantic import Field
from torch import nn

from recon.core import BuildContext, Encoder, FeatureSpec, Params, hookimpl, load_into, torchvision_weights

_WIDTH = {"resnet18": 512, "resnet34": 512, "resnet50": 2048, "resnet101": 2048}


class ResNetParams(Params):
    arch: Literal["resnet18", "resnet34", "resnet50", "resnet101"] = "resnet50"
    weights: str = Field("IMAGENET1K_V1", description="none, IMAGENET1K_V1 (from the torch cache) or a state-dict path")
    output: Literal["pooled", "spatial"] = "pooled"
    stage: int = Field(4, ge=1, le=4, description="for spatial output: the last residual stage kept (1-4)")
    freeze: bool = Field(False, description="keep the backbone's weights fixed")


def _stage_channels(arch: str, stage: int) -> int:
    return _WIDTH[arch] // 2 ** (4 - stage)


class ResNetEncoder(Encoder):
    name = "resnet"
    summary = "torchvision ResNet-18/34/50/101; pooled vector per view or a stage's feature map"
    Params = ResNetParams

    def __init__(self, params: ResNetParams, ctx: BuildContext):
        super().__init__()
        net = getattr(torchvision.models, params.arch)(weights=None)
        _load_weights(net, params)
        layers = [net.conv1, net.bn1, net.relu, net.maxpool, net.layer1, net.layer2, net.layer3, net.layer4]
        if params.output == "pooled":
            self.body = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten())
            self.out_spec = FeatureSpec("pooled", _WIDTH[params.arch])
        else:
            self.body = nn.Sequential(*layers[: 4 + params.stage])
            size = -(-ctx.image_size // 2 ** (params.stage + 1))
            self.out_spec = FeatureSpec("spatial", _stage_channels(params.arch, params.stage), (size, size))
        if params.freeze:
            self.body.requires_grad_(False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b, v = images.shape[:2]
        out = self.body(images.flatten(0, 1))
        return out.unflatten(0, (b, v))


def _load_weights(net: nn.Module, params: ResNetParams) -> None:
    what = f"encoder 'resnet' ({params.arch})"
    found = torchvision_weights(params.arch, params.weights, what)
    if found is not None:
        load_into(net, found[0], what, found[1])


@hookimpl
def recon_stages():
    return [ResNetEncoder]
