"""Any timm model as a view encoder: its pooled features, or one of its feature maps."""

from __future__ import annotations

from typing import Literal

import torch
from pydantic import Field

from recon.core import (
    BuildContext,
    Encoder,
    FeatureSpec,
    Params,
    PluginError,
    hookimpl,
    load_into,
    load_state_dict_file,
)


class TimmParams(Params):
    model: str = Field("resnet18", description="a timm model name (see timm.list_models)")
    weights: str = Field("none", description="none, or the path of a state-dict file for this model")
    output: Literal["pooled", "spatial"] = "pooled"
    feature_index: int = Field(-1, description="for spatial output: which of the model's feature maps")
    freeze: bool = False


class TimmEncoder(Encoder):
    name = "timm"
    summary = "any timm backbone; pooled features or one of its feature maps"
    Params = TimmParams

    def __init__(self, params: TimmParams, ctx: BuildContext):
        super().__init__()
        import timm

        if not timm.is_model(params.model):
            close = timm.list_models(f"*{params.model}*")[:8]
            raise PluginError(
                f"encoder 'timm': unknown timm model {params.model!r}"
                + (f"; similar: {', '.join(close)}" if close else "; see timm.list_models()")
            )
        spatial = params.output == "spatial"
        kwargs = {"features_only": True, "out_indices": (params.feature_index,)} if spatial else {"num_classes": 0}
        self.net = timm.create_model(params.model, pretrained=False, **kwargs)
        if params.weights.lower() != "none":
            what = f"encoder 'timm' ({params.model})"
            state = load_state_dict_file(params.weights, what)
            if not spatial:
                state = {k: v for k, v in state.items() if k in self.net.state_dict()}
            load_into(self.net, state, what, params.weights)
        if spatial:
            info = self.net.feature_info
            reduction = info.reduction()[-1]
            size = -(-ctx.image_size // reduction)
            self.out_spec = FeatureSpec("spatial", info.channels()[-1], (size, size))
        else:
            self.out_spec = FeatureSpec("pooled", self.net.num_features)
        if params.freeze:
            self.net.requires_grad_(False)
        self.spatial = spatial

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b, v = images.shape[:2]
        out = self.net(images.flatten(0, 1))
        if self.spatial:
            out = out[-1]
        return out.unflatten(0, (b, v))


@hookimpl
def recon_stages():
    return [TimmEncoder]
