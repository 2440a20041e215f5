"""The lift fuser's fused view statistics against autograd's plain composition, in one process.

    python bench/lift_fusion.py --pipeline recon_lift_cpu --threads 2

Both run the pipeline's lift fuser, same weights, forward and backward, on the same maps: "recon"
as the fuser does (each view's volume a strided view of its map, the minimum, maximum and mean
reduced view by view, the projection as matrix products of each part); "plain" as autograd
composes it (the views stacked into one tensor, reduced over it, the statistics concatenated and
projected by the 1x1x1 convolution in the trainer's channels-last layout). The two alternate, in
rounds; each figure is a median. Their outputs and gradients are checked to agree first. Then the
same for a whole training step of the model, with the fuser's forward swapped for the plain one.
"""

from __future__ import annotations

import argparse
import functools

import torch

from recon.core import FusionOutput, build_model, load_pipeline
from recon.core.bench.model import alternate, random_init, random_target, training_step
from recon.core.contracts.geometry import camera_to_grid, interval_volume, resample_maps
from recon.core.run.device import fast_layout
from recon.plugins.fusers.lift import LiftFuser, _pairwise_distances

_PLAIN = {"mean": lambda v: v.mean(dim=1), "max": lambda v: v.max(dim=1).values, "min": lambda v: v.min(dim=1).values}


def plain_fusion(fuser: LiftFuser, features: torch.Tensor, views: tuple[str, ...]) -> FusionOutput:
    """The fuser's output as autograd composes it (no attention: the fuser's own path)."""
    r, aux = fuser.resolution, None
    lifted = [camera_to_grid(m[..., None].expand(*m.shape, r), name)  # the broadcast flipped: a copy
              for m, name in zip(resample_maps(features, r, fuser.sampling).unbind(1), views)]
    groups = [torch.stack(lifted, dim=1)]
    if fuser.intervals:
        aux = fuser.ray_maps(features, views)
        aux["views"] = views
        hit = torch.sigmoid(aux["hit"])
        groups.append(
            torch.stack(
                [
                    interval_volume(hit[:, i], aux["near"][:, i], aux["far"][:, i], name, fuser.sharpness)
                    for i, name in enumerate(views)
                ],
                dim=1,
            )[:, :, None]
        )
    stats = []
    for statistic in fuser.fusion:
        if statistic == "pairs":
            stats.append(_pairwise_distances(list(groups[0][:, :, fuser.compared].unbind(1))))
        else:
            stats += [_PLAIN[statistic](volumes) for volumes in groups]
    fused = torch.cat(stats, dim=1)
    return FusionOutput(fuser.project(fused) if fuser.project is not None else fused, None, aux)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pipeline", default="recon_lift_cpu", help="a pipeline whose fuser is lift")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch", type=int, help="default: the pipeline's training batch")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    spec = random_init(load_pipeline(args.pipeline))
    model = fast_layout(build_model(spec), torch.device("cpu")).train()
    fuser = model.fuser
    if not isinstance(fuser, LiftFuser) or "attention" in fuser.fusion:
        raise SystemExit(f"error: {args.pipeline}'s fuser is not a lift fuser without attention")
    views, spec_in = tuple(spec.data.views), model.encoder.out_spec
    batch = args.batch or spec.train.batch_size
    features = torch.randn(
        batch, len(views), spec_in.channels, *spec_in.size, generator=torch.Generator().manual_seed(0)
    )
    features.requires_grad_(True)
    upstream = torch.randn(fuser(features, views).fused.shape)
    plain_forward = functools.partial(plain_fusion, fuser)

    def fusion_step(fn):
        features.grad = None
        out = fn(features, views).fused
        (out * upstream).sum().backward()
        return out.detach(), features.grad

    for a, b in zip(fusion_step(fuser), fusion_step(plain_forward)):  # random maps: no two views tie
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    fusion = alternate(
        {"recon": lambda: fusion_step(fuser), "plain": lambda: fusion_step(plain_forward)}, args.repeats, args.rounds
    )

    # The whole training step, as the trainer runs it (its loss and the fuser's ray terms), with
    # the fuser's forward swapped.
    images = torch.randn(batch, len(views), 3, spec.data.image_size, spec.data.image_size)
    one_step, _ = training_step(spec, model, images, random_target(spec, batch))

    def train_step(plain: bool):
        if plain:
            fuser.forward = plain_forward
        one_step()
        fuser.__dict__.pop("forward", None)

    step = alternate({"recon": lambda: train_step(False), "plain": lambda: train_step(True)}, args.repeats, args.rounds)
    where = f"batch {batch}, {args.threads} thread(s)"
    for what, t in (("the lift fuser forward and backward", fusion), ("a training step", step)):
        print(
            f"{spec.name}, {what} at {where}: recon {t['recon'] * 1e3:.1f} ms, plain {t['plain'] * 1e3:.1f} ms, "
            f"{t['plain'] / t['recon']:.2f}x"
        )


if __name__ == "__main__":
    main()
