"""The typed pipeline spec: the strict top-level schema of a pipeline file.

Stage ``params`` are plain mappings here; after the registry lookup each is validated by its
plugin's own ``Params`` model (see :mod:`.loader`), so third-party plugins need no change here.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Optional, Union

from pydantic import Field, StrictInt, field_validator

from ..contracts.nodes import StageSpec, Strict
from .data import DataSpec

# A threshold or any other probability: strictly between 0 and 1 (floats are finite in every Strict model).
Probability = Annotated[float, Field(gt=0, lt=1)]
# Integers are strict: YAML's `true` is not 1, nor 2.5 rounded. A seed feeds numpy's legacy seeding too.
Seed = Annotated[StrictInt, Field(ge=0, lt=2**32)]
# What inference computes in (eval.precision); auto chooses by the device (recon.core.run.device).
InferencePrecision = Literal["auto", "float32", "bfloat16", "float16"]


class ModelSpec(Strict):
    encoder: StageSpec
    fuser: StageSpec
    decoder: StageSpec


class TrainSpec(Strict):
    epochs: StrictInt = Field(100, ge=1)
    batch_size: StrictInt = Field(8, ge=1)
    lr: float = Field(5e-4, gt=0)
    weight_decay: float = Field(1e-4, ge=0)
    optimizer: Literal["adam", "adamw"] = "adam"
    scheduler: Literal["cosine", "none"] = "cosine"
    accumulation_steps: StrictInt = Field(2, ge=1)
    amp: bool = Field(True, description="mixed precision: float16 with a gradient scaler on CUDA")
    amp_cpu_bfloat16: Union[bool, Literal["auto"]] = Field(
        False, description="bfloat16 autocast on CPU when amp is on; auto: only where the CPU computes bfloat16 "
                           "natively (AVX512-BF16 or AMX-BF16), float32 elsewhere, where emulated bfloat16 is slower")
    early_stopping_patience: StrictInt = Field(15, ge=0, description="epochs without a better val IoU; 0 = off")
    grad_clip: Optional[float] = Field(None, gt=0)
    ema: Optional[float] = Field(None, gt=0, lt=1, description="experimental (docs/experiments.md): decay of a "
                                 "moving average of the weights, updated "
                                 "after every optimiser step; validation, best.pt and evaluation use the average")
    device: str = Field("auto", description="auto, cpu, cuda or cuda:N")
    seed: Seed = 0
    max_steps_per_epoch: Optional[StrictInt] = Field(None, ge=1, description="cap on batches per epoch (quick runs)")
    sync_batchnorm: bool = Field(False, description="SyncBatchNorm across DDP processes (CUDA only)")
    init: Optional[str] = Field(None, description="a recon checkpoint (e.g. RUN/checkpoints/best.pt) whose model "
                                "weights start the run (fine-tuning): its model must be this pipeline's, weight for "
                                "weight; the optimiser, schedule and epochs start afresh")


class EvalSpec(Strict):
    threshold: Union[float, Literal["val"]] = Field(
        "val", description="binarise at p >= threshold; 'val' picks it on the validation split"
    )
    sweep: list[Probability] = Field(default_factory=lambda: [0.2, 0.3, 0.4, 0.5, 0.6], min_length=1)
    split: Literal["train", "val", "test"] = "test"
    batch_size: StrictInt = Field(8, ge=1)
    fscore_tau: float = Field(0.01, gt=0, le=1, description="F-score distance, as a fraction of the cube's side")
    report_samples: StrictInt = Field(4, ge=0, description="test samples drawn in 3D in report.html")
    symmetries: bool = Field(False, description="average each prediction over the 8 turns of the cube that keep up "
                             "up: the five views reordered, other views' cameras turned (a fuser that reads cameras); "
                             "the model runs once per turn")
    precision: InferencePrecision = Field(
        "auto", description="what evaluation, reconstruction and serving compute in (training's is train.amp): "
        "auto is bfloat16 on a CPU that computes it natively, float32 on one that does not; bfloat16 on a CUDA GPU "
        "that has it, else float16. Losses, logits and metrics stay float32; checkpoints are float32 whatever it is")

    @field_validator("threshold", mode="before")
    @classmethod
    def _threshold(cls, v: Any) -> Any:
        # One message for both forms, where the union alone would report a failure for each.
        if v == "val":
            return v
        try:
            number = float(v) if not isinstance(v, bool) else math.nan
        except (TypeError, ValueError):
            number = math.nan
        if not 0 < number < 1:  # nan and inf fail here too
            raise ValueError("a threshold strictly between 0 and 1 is needed, or 'val' (chosen on the validation "
                             "split)")
        return number


class PipelineSpec(Strict):
    name: str = Field("unnamed", description="names the run folder runs/<name>-<date>-<time>: a plain file name")
    description: str = ""
    data: DataSpec = Field(default_factory=DataSpec)
    model: ModelSpec
    loss: StageSpec
    postproc: list[StageSpec] = Field(default_factory=list)
    train: TrainSpec = Field(default_factory=TrainSpec)
    eval: EvalSpec = Field(default_factory=EvalSpec)

    @field_validator("name")
    @classmethod
    def _plain_file_name(cls, v: str) -> str:
        if not v.strip() or v in (".", "..") or "/" in v or "\\" in v or not v.isprintable():
            raise ValueError("a pipeline's name must be a plain, non-empty file name (no '/' or '\\', not '.' or "
                             "'..', no control characters): it names the run folder runs/<name>-<date>-<time>")
        return v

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
