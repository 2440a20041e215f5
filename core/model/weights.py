"""Pretrained weights from local files only: the torch hub cache, the timm cache, or a path.

Nothing here downloads. When a file is missing the error says which file to place where.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import torch
import torchvision

from ..contracts.errors import CheckpointError, PluginError


def torch_hub_file(url: str) -> Path:
    """Where ``torch.hub.load_state_dict_from_url`` would cache ``url``."""
    return Path(torch.hub.get_dir()) / "checkpoints" / os.path.basename(url)


def load_state_dict_file(path: str | Path, what: str) -> dict[str, torch.Tensor]:
    """A state dict from a ``.pt``/``.pth`` file (never executes pickled code) or ``.safetensors``."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise PluginError(f"weights file for {what} not found: {path}")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(path))
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(f"cannot read weights for {what} from {path}: {type(e).__name__}: {e}") from e
    for key in ("state_dict", "model"):
        if isinstance(state, dict) and isinstance(state.get(key), dict):
            state = state[key]
    if not isinstance(state, dict):
        raise CheckpointError(f"{path} does not hold a state dict for {what}")
    return state


def load_into(module: torch.nn.Module, state: dict[str, torch.Tensor], what: str, source: str) -> None:
    """Load ``state`` strictly, with an error listing the keys that do not fit."""
    missing, unexpected = module.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise CheckpointError(
            f"weights from {source} do not fit {what}: "
            f"{len(missing)} missing keys (e.g. {missing[:3]}), {len(unexpected)} unexpected (e.g. {unexpected[:3]})"
        )


def torchvision_weights(
    arch: str, weights: str, what: str, random_init: str = "--set model.encoder.params.weights=none"
) -> Optional[tuple[dict[str, torch.Tensor], str]]:
    """The state dict a stage's ``weights`` parameter names, and where it came from.

    ``none`` gives None (random initialisation); a torchvision weights name such as
    ``IMAGENET1K_V1`` is read from the torch hub cache, with an error that says which file to put
    where (``random_init``: the overrides that train without them); anything else is a path to a
    state-dict file.
    """
    if weights.lower() == "none":
        return None
    if not weights.upper().startswith("IMAGENET"):
        return load_state_dict_file(weights, what), weights
    enum = torchvision.models.get_model_weights(arch)
    if weights.upper() not in enum.__members__:
        raise PluginError(
            f"{what}: unknown weights {weights!r}; choose none, a state-dict path, or one of "
            + ", ".join(w.name for w in enum)
        )
    chosen = enum[weights.upper()]
    cached = torch_hub_file(chosen.url)
    if not cached.is_file():
        raise PluginError(
            f"{what}: the {chosen.name} weights are not in the torch cache and recon never downloads them.\n"
            f"  put {cached.name} (from {chosen.url}) at {cached}\n"
            f"  or pass a file: --set model.encoder.params.weights=/path/to/{cached.name}\n"
            f"  or train from random initialisation: {random_init}"
        )
    return load_state_dict_file(cached, what), str(cached)
