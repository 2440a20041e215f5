"""From a validated pipeline spec to stages, and from stages to one :class:`Reconstructor`.

The builder checks at build time that neighbouring stages fit (what the encoder gives is what the
fuser takes, and so on), so no variant needs a special case anywhere else.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from ..config.schema import PipelineSpec
from ..contracts.errors import PipelineError
from ..contracts.features import describe_kind
from ..contracts.stages import BuildContext, PostProcessor
from ..registry import build_stage, get_registry
from .reconstructor import Reconstructor


def context(spec: PipelineSpec) -> BuildContext:
    return BuildContext(views=tuple(spec.data.views), image_size=spec.data.image_size, resolution=spec.data.resolution)


def _check_fit(where: str, stage: str, name: str, takes: frozenset[str], given, giver: str) -> None:
    if given.kind not in takes:
        wanted = " or ".join(describe_kind(k) for k in sorted(takes))
        raise PipelineError(
            f"{stage} {name!r} at {where} takes {wanted}, but {giver} gives {given.describe()}; "
            "choose stages whose shapes fit (see `recon plugins`)"
        )


def build_model(spec: PipelineSpec) -> Reconstructor:
    """The assembled model: images ``[B, V, 3, H, W]`` (with view names) to logits ``[B, R, R, R]``."""
    registry = get_registry()
    ctx = context(spec)
    m = spec.model
    encoder = build_stage("encoder", m.encoder, ctx)

    fuser_cls = registry["fuser"].get(m.fuser.type).cls
    _check_fit("model.fuser", "fuser", m.fuser.type, fuser_cls.takes, encoder.out_spec, f"encoder {m.encoder.type!r}")
    fuser = build_stage("fuser", m.fuser, replace(ctx, input=encoder.out_spec))

    decoder_cls = registry["decoder"].get(m.decoder.type).cls
    _check_fit("model.decoder", "decoder", m.decoder.type, decoder_cls.takes, fuser.out_spec, f"fuser {m.fuser.type!r}")
    decoder = build_stage("decoder", m.decoder, replace(ctx, input=fuser.out_spec))
    if decoder.resolution != ctx.resolution:
        raise PipelineError(
            f"decoder {m.decoder.type!r} at model.decoder makes {decoder.resolution}^3 grids, but "
            f"data.resolution is {ctx.resolution}; set one to the other"
        )
    return Reconstructor(encoder, fuser, decoder, ctx.views)


def build_loss(spec: PipelineSpec):
    return build_stage("loss", spec.loss, context(spec))


class PostprocChain:
    """The post-processing stages in their declared order, from probabilities to occupancy.

    A chain that does not binarise ends with ``p >= threshold`` at the declared threshold.
    """

    def __init__(self, steps: Sequence[PostProcessor]):
        state = "probabilities"
        for i, step in enumerate(steps):
            if step.takes != state:
                raise PipelineError(
                    f"postproc.{i} {step.name!r} takes {step.takes}, but the chain holds {state} there "
                    "(put probability steps such as gaussian before threshold, morphology after it)"
                )
            state = step.gives
        self.steps = list(steps)

    def __call__(self, probabilities: np.ndarray, threshold: float) -> np.ndarray:
        x = np.asarray(probabilities)
        for step in self.steps:
            x = step(x, threshold)
        return x if x.dtype == bool else x >= threshold

    def __len__(self) -> int:
        return len(self.steps)

    def __repr__(self) -> str:
        return " -> ".join(s.name for s in self.steps) or "(threshold only)"


def build_postproc(spec: PipelineSpec) -> PostprocChain:
    ctx = context(spec)
    return PostprocChain([build_stage("postproc", s, ctx) for s in spec.postproc])
