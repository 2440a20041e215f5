"""recon's 3D decoder kernels against PyTorch's plain modules on one pipeline's decoder, in one process.

    python bench/decoder_kernels.py --pipeline enhanced_pix2vox_cpu --threads 1

"Plain" runs the same decoder, same weights, as ``nn.Sequential`` (an ``nn.Upsample`` copy, then
the convolution) with every convolution by ``F.conv3d`` (oneDNN still taken for a single sample);
"recon" uses :class:`recon.core.UpsamplingSequential` and :class:`recon.core.Conv3d` as the
decoder does. The two alternate, in rounds, and each figure is a median.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch import nn

import recon.core.model.layers as layers
from recon.core import build_model, load_pipeline
from recon.core.model.inference import optimise_for_inference

RECON = (layers.UpsamplingSequential.forward, layers.Conv3d._conv_forward)


def _plain_conv(self, input, weight, bias):
    if self.padding_mode != "zeros" or not isinstance(self.padding, tuple):
        return nn.Conv3d._conv_forward(self, input, weight, bias)
    return layers.conv3d(input, weight, bias, self.padding, self.stride, self.dilation, self.groups)


def _use(recon: bool) -> None:
    layers.UpsamplingSequential.forward, layers.Conv3d._conv_forward = (
        RECON if recon else (nn.Sequential.forward, _plain_conv)
    )


def _compare(name: str, run, repeats: int, rounds: int) -> None:
    times = {True: [], False: []}
    for _ in range(rounds):
        for recon in (True, False):
            _use(recon)
            run()  # warm-up after the switch
            for _ in range(repeats):
                start = time.perf_counter()
                run()
                times[recon].append(time.perf_counter() - start)
    new, plain = statistics.median(times[True]), statistics.median(times[False])
    print(f"{name}: recon {new * 1e3:.2f} ms, plain {plain * 1e3:.2f} ms, {plain / new:.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pipeline", default="enhanced_pix2vox_cpu", help="a pipeline whose decoder is conv3d")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--rounds", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    spec = load_pipeline(args.pipeline, overrides=["model.encoder.params.weights=none"])
    model = build_model(spec)
    decoder = model.decoder
    if not isinstance(getattr(decoder, "conv", None), layers.UpsamplingSequential):
        raise SystemExit(
            f"pipeline {args.pipeline!r}: its decoder ({type(decoder).__name__}) is not the conv3d decoder"
        )
    width = decoder.fc[0].in_features
    views, size = tuple(spec.data.views), spec.data.image_size
    folded = optimise_for_inference(model, torch.randn(2, len(views), 3, size, size), views).model.decoder
    print(f"{args.pipeline}: decoder to {decoder.resolution}^3, {args.threads} thread(s)")
    for batch in (1, args.batch):
        vector = torch.randn(batch, width)
        with torch.inference_mode():
            _compare(
                f"inference (batch norms folded), batch {batch}", lambda: folded(vector), args.repeats, args.rounds
            )
    decoder.train()
    vector = torch.randn(args.batch, width)

    def step():
        decoder.zero_grad(set_to_none=True)
        decoder(vector).mean().backward()

    _compare(f"training forward and backward, batch {args.batch}", step, args.repeats, args.rounds)
    _use(True)


if __name__ == "__main__":
    main()
