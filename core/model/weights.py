"""Pretrained weights from local files only: the torch hub cache, the timm cache, or a path.

Nothing here downloads. When a file is missing the error says which file to place where.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from ..errors import CheckpointError, PluginError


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
