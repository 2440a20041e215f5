"""The typed pipeline spec: the strict top-level schema of a pipeline file.

Stage ``params`` are plain mappings here; after the registry lookup each is validated by its
plugin's own ``Params`` model (see :mod:`.loader`), so third-party plugins need no change here.
"""

from __future__ import annotations

from typing import Literal, Optional, Union

from pydantic import Field

from ..contracts.nodes import StageSpec, Strict
from .data import DataSpec


class ModelSpec(Strict):
    encoder: StageSpec
    fuser: StageSpec
    decoder: StageSpec


class TrainSpec(Strict):
    epochs: int = Field(100, ge=1)
    batch_size: int = Field(8, ge=1)
    lr: float = Field(5e-4, gt=0)
    weight_decay: float = Field(1e-4, ge=0)
    optimizer: Literal["adam", "adamw"] = "adam"
    scheduler: Literal["cosine", "none"] = "cosine"
    accumulation_steps: int = Field(2, ge=1)
    amp: bool = Field(True, description="mixed precision: float16 with a gradient scaler on CUDA")
    amp_cpu_bfloat16: Union[bool, Literal["auto"]] = Field(
        False, description="bfloat16 autocast on CPU when amp is on; auto: only where the CPU computes bfloat16 "
                           "natively (AVX512-BF16 or AMX-BF16), float32 elsewhere, where emulated bfloat16 is slower")
    early_stopping_patience: int = Field(15, ge=0, description="epochs without a better val IoU; 0 = off")
    grad_clip: Optional[float] = Field(None, gt=0)
    ema: Optional[float] = Field(None, gt=0, lt=1, description="experimental (docs/experiments.md): decay of a "
                                 "moving average of the weights, updated "
                                 "after every optimiser step; validation, best.pt and evaluation use the average")
    device: str = Field("auto", description="auto, cpu, cuda or cuda:N")
    seed: int = 0
    max_steps_per_epoch: Optional[int] = Field(None, ge=1, description="cap on batches per epoch (quick runs)")
    sync_batchnorm: bool = Field(False, description="SyncBatchNorm across DDP processes (CUDA only)")


class EvalSpec(Strict):
    threshold: Union[float, Literal["val"]] = Field(
        "val", description="binarise at p >= threshold; 'val' picks it on the validation split"
    )
    sweep: list[float] = Field(default_factory=lambda: [0.2, 0.3, 0.4, 0.5, 0.6], min_length=1)
    split: Literal["train", "val", "test"] = "test"
    batch_size: int = Field(8, ge=1)
    fscore_tau: float = Field(0.01, gt=0, description="F-score distance, as a fraction of the cube's side")
    report_samples: int = Field(4, ge=0, description="test samples drawn in 3D in report.html")
    symmetries: bool = Field(False, description="average each prediction over the turns of the cube that map the "
                             "views onto themselves (8 for the five views; the model runs once per turn)")


class PipelineSpec(Strict):
    name: str = "unnamed"
    description: str = ""
    data: DataSpec = Field(default_factory=DataSpec)
    model: ModelSpec
    loss: StageSpec
    postproc: list[StageSpec] = Field(default_factory=list)
    train: TrainSpec = Field(default_factory=TrainSpec)
    eval: EvalSpec = Field(default_factory=EvalSpec)

    def stage_specs(self) -> list[tuple[str, str, StageSpec]]:
        """Every stage with its key path and stage kind, in data-flow order."""
        out = [
            ("data.source", "dataset", self.data.source),
            ("model.encoder", "encoder", self.model.encoder),
            ("model.fuser", "fuser", self.model.fuser),
            ("model.decoder", "decoder", self.model.decoder),
            ("loss", "loss", self.loss),
        ]
        out += [(f"postproc.{i}", "postproc", s) for i, s in enumerate(self.postproc)]
        return out
