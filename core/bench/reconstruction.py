"""The end-to-end time of reconstructing a user's views (decode, preprocess, model, post-process,
write), set beside the bare encoder on the same tensors: ``recon bench --checkpoint CKPT``."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Callable, Optional, Sequence, Union

import torch

from ..data import layout
from ..data.generator import Settings, generate_sample
from ..reconstruct.export import write_outputs
from ..reconstruct.pipeline import ReconstructionPipeline, samples_in, views_in_folder
from .timing import wall_seconds


def _timed(fn: Callable[[], object], repeats: int) -> float:
    return wall_seconds(fn, repeats, warmup=1, reduce=min)


def _synthetic_sample(pipe: ReconstructionPipeline, folder: Path) -> dict[str, Path]:
    spec = pipe.spec.data
    settings = Settings(spec.seed, spec.resolution, spec.image_size, pipe.trained_views, tuple(spec.kinds),
                        spec.pose, 16, "exact")
    sample = generate_sample(settings, 0)
    layout.write_sample(folder, sample)
    return views_in_folder(folder / layout.SAMPLES / sample.id)


BENCH_FORMATS = ("npy", "binvox", "obj", "html")


def benchmark(checkpoint: Union[str, Path], views_dir: Optional[Path] = None, repeats: int = 5,
              batch: int = 8, formats: Sequence[str] = BENCH_FORMATS) -> dict[str, float]:
    """End-to-end time of one 5-view sample (decode, preprocess, model, post-process, write)
    against the bare encoder on the same tensors, and batch throughput; all in this process."""
    pipe = ReconstructionPipeline.from_checkpoint(checkpoint)
    with tempfile.TemporaryDirectory(prefix="recon-bench-") as tmp:
        views = samples_in(views_dir)[0][1] if views_dir else _synthetic_sample(pipe, Path(tmp) / "data")
        out = Path(tmp) / "out"
        prepared = pipe.prepare(views)
        images = prepared.tensor[None]

        def end_to_end():
            write_outputs(pipe.reconstruct(views), out, formats)

        def encoder():
            with torch.inference_mode():
                pipe.model.encoder.encode(images)

        def model_only():
            pipe.run(images, prepared.views)

        stacked = torch.stack([prepared.tensor] * batch)
        figures = {
            "end_to_end_s": _timed(end_to_end, repeats),
            "reconstruct_s": _timed(lambda: pipe.reconstruct(views), repeats),
            "model_and_postproc_s": _timed(model_only, repeats),
            "encoder_s": _timed(encoder, repeats),
            "batch_per_sample_s": _timed(lambda: pipe.run(stacked, prepared.views), repeats) / batch,
        }
        many = [(f"s{i}", views) for i in range(batch)]
        figures["batch_pipeline_per_sample_s"] = (
            _timed(lambda: list(pipe.reconstruct_many(many, batch)), repeats) / batch
        )
    return figures


def print_benchmark(figures: dict[str, float], checkpoint, batch: int, formats: Sequence[str]) -> None:
    enc = figures["encoder_s"]
    print(
        f"checkpoint {checkpoint}, torch threads {torch.get_num_threads()}, batch {batch}, writing {','.join(formats)}"
    )
    rows = [
        ("end to end, one sample (decode, preprocess, model, postproc, write)", figures["end_to_end_s"]),
        ("  of which reconstruct() without writing", figures["reconstruct_s"]),
        ("model + postproc, one sample", figures["model_and_postproc_s"]),
        ("bare encoder, same 5 images", enc),
        (f"model + postproc per sample, batch of {batch}", figures["batch_per_sample_s"]),
        (f"reconstruct_many per sample, batch of {batch} (no writing)", figures["batch_pipeline_per_sample_s"]),
    ]
    for label, seconds in rows:
        print(f"  {label:<72} {seconds * 1e3:9.1f} ms   {seconds / enc:6.2f} x encoder")
    print(
        f"  batch throughput: {1.0 / figures['batch_pipeline_per_sample_s']:.1f} samples/s "
        f"(one at a time: {1.0 / figures['end_to_end_s']:.1f} samples/s end to end)"
    )
