"""Camera-aware lifting: each view's feature map is extruded through its camera into a voxel grid,
and the views are fused per voxel.

Each voxel samples each view's map where its centre projects through the view's camera (the
batch's ``cameras``; for the conventions' five views, their table), so the cameras may be
perspective or orthographic at any pose, the map and the grid may have any sizes, and the views
may be any number in any order. For the five axis-aligned views the lifted map is a strided view
of the map itself (no ``R'^3`` copy).

With ``intervals`` the encoder's first three channels are also read, per pixel, as whether the
view's ray meets the object and where it enters and leaves it; the soft interval along each ray
is lifted as one more channel (so its per-voxel minimum over views is a visual hull carved in
depth too), and training supervises the three maps with the target grid's own intervals. A
view cannot see how far away the object is (it may be anywhere in the cube), only how its
surface runs in depth; so entry and exit are read as fractions of the span that the hull of
all the views' predicted silhouettes leaves each ray, which the other views fix. A view cannot see
where its rays leave the object either; with ``exits: opposite`` a view whose opposite view is
given (front and back, left and right) reads its exits off that view's entries, the same rays
from the side that sees that surface, and predicts its own only where no view looks back.
"""

from __future__ import annotations

from typing import Any, Literal, Optional

import torch
import torch.nn.functional as F
from pydantic import Field, model_validator
from torch import nn

from recon.core import (
    CAMERA_DIM,
    BuildContext,
    Conv3d,
    FeatureSpec,
    Fuser,
    FusionOutput,
    Params,
    PipelineError,
    ShapeError,
    as_seen_from,
    hookimpl,
    hull_rays,
    interval_through,
    lift_through,
    opposite_view,
    rays_of_grid,
    resample_maps,
    table_cameras,
    table_view,
)

Statistic = Literal["mean", "max", "min", "attention", "pairs", "variance"]
# The fraction of the hull's span that an entry or exit map of zeros carves from its end of a ray,
# so that a fresh encoder starts near the hull rather than carving it away. The fraction is the map
# plus this, unbounded: a sigmoid of it saturated at the hull's ends, where most rays of a round
# object enter, and depths that went there stopped learning. Measured: a small 2D depth network
# trained on a ball's rays stalled at the hull's own depth loss with the sigmoid, and fell to 37%
# of it with the linear fraction; recon_lift_cpu's test IoU went from 0.785 to 0.791.
_CARVED_AT_ZERO = 0.125
_REDUCED = ("min", "max", "mean")


class LiftParams(Params):
    resolution: Optional[int] = Field(None, ge=2, description="side R' of the lifted grid; default: data.resolution")
    fusion: list[Statistic] = Field(
        default_factory=lambda: ["mean", "max"], min_length=1,
        description="per-voxel statistics over views, concatenated; attention: learned per-voxel softmax over views; "
                    "pairs: each pair of views' mean squared feature difference (V(V-1)/2 channels, the pipeline's "
                    "views only); variance: the views' variance of those features (1 channel, any views)",
    )
    channels: Optional[int] = Field(None, ge=1, description="1x1x1 projection of the statistics to C'; none: keep them")
    sampling: Literal["bilinear", "nearest"] = "bilinear"
    pair_channels: Optional[int] = Field(
        None,
        ge=1,
        description="pairs and variance compare only the maps' last N channels "
        "(3: the RGB that unet2d's image option appends); none: all past the intervals'",
    )
    intervals: bool = Field(
        False,
        description="read channels 0-2 as each ray's hit, entry and exit depth; "
        "lift the soft interval as one more channel, supervised by the target's",
    )
    exits: Literal["predicted", "opposite"] = Field(
        "predicted",
        description="intervals: where each ray leaves the "
        "object; opposite: read off the opposite view's entries where "
        "that view is given, predicted elsewhere",
    )
    inside_hull: bool = Field(
        False,
        description="intervals: keep the prediction inside the hull of the views' predicted silhouettes (a "
        "voxel's logit is at most its views' lowest hit logit), so the network only carves what they leave",
    )
    hull_misses: int = Field(
        0,
        ge=0,
        description="inside_hull: a voxel stays inside the cap where all but N of its views' silhouettes hold "
        "it (the cap is its views' (N+1)-th lowest hit logit; with V views at most V-1 are forgiven), so a "
        "thin part that one silhouette misses is left for the 3D network to judge",
    )
    interval_weight: float = Field(1.0, ge=0, description="weight of the intervals' loss terms in training")
    sharpness: float = Field(4.0, gt=0, description="slope of the soft interval's edges, per voxel")

    @model_validator(mode="after")
    def _settings_that_need_another(self) -> "LiftParams":
        if self.exits != "predicted" and not self.intervals:
            raise ValueError("exits sets where the intervals' rays leave the object, and intervals is false")
        if self.inside_hull and not self.intervals:
            raise ValueError("inside_hull carves inside the intervals' predicted silhouettes, and intervals is false")
        if self.hull_misses and not self.inside_hull:
            raise ValueError("hull_misses sets which voxels inside_hull keeps, and inside_hull is false")
        if self.pair_channels is not None and not {"pairs", "variance"} & set(self.fusion):
            raise ValueError("pair_channels sets how pairs and variance compare, and fusion has neither")
        return self


class LiftFuser(Fuser):
    name = "lift"
    summary = ("extrudes each view's map through its camera, fuses per voxel over any views and cameras "
               "(optionally carving each ray's interval)")
    uses_cameras = True
    Params = LiftParams
    takes = frozenset({"spatial"})
    # Tried and not kept (docs/experiments.md, docs/generalisation.md): carving finer than the lifted
    # grid; pairs of the views' own images at a finer side; each view's lifted features as channels
    # of its own; silhouettes supervised at the encoder map's own side (hits: map), or over each
    # pixel's whole footprint (ray_footprint).
    retired = {"interval_resolution": None, "pair_source": "features", "pair_resolution": None, "hits": "rays"}

    def __init__(self, params: LiftParams, ctx: BuildContext):
        super().__init__()
        self.resolution = params.resolution or ctx.resolution
        self.views = tuple(ctx.views)
        self.fusion = tuple(params.fusion)
        self.reduced = tuple(s for s in self.fusion if s in _REDUCED)  # fused by _ViewStatistics
        # Each pair of views has its own channels, so pairs serve the pipeline's views only.
        self.any_views = "pairs" not in self.fusion
        self.sampling = params.sampling
        self.intervals, self.interval_weight, self.sharpness = (
            params.intervals,
            params.interval_weight,
            params.sharpness,
        )
        self.exits, self.inside_hull, self.hull_misses = params.exits, params.inside_hull, params.hull_misses
        c = ctx.input.channels
        if self.intervals and c < 3:
            raise PipelineError(
                f"fuser 'lift' at model.fuser.params.intervals: intervals read the encoder's first 3 channels "
                f"(hit, entry, exit), but {ctx.input.describe()} has {c}; give the encoder out_channels >= 3"
            )
        pairs = len(ctx.views) * (len(ctx.views) - 1) // 2
        if "pairs" in self.fusion and not pairs:
            raise PipelineError(
                f"fuser 'lift' at model.fuser.params.fusion: 'pairs' compares views two by two, "
                f"but the pipeline has one view ({ctx.views[0]})"
            )
        compares = [s for s in ("pairs", "variance") if s in self.fusion]
        if compares and self.intervals and c == 3:
            raise PipelineError(
                f"fuser 'lift' at model.fuser.params.fusion: {compares[0]!r} compares the features past the "
                f"intervals' 3 channels, and {ctx.input.describe()} has no more; give the encoder "
                "out_channels > 3"
            )
        if params.pair_channels and params.pair_channels > c - 3 * self.intervals:
            raise PipelineError(
                f"fuser 'lift' at model.fuser.params.pair_channels: {params.pair_channels} channels asked, "
                f"but {ctx.input.describe()} has {c - 3 * self.intervals} past the intervals'"
            )
        self.compared = slice(c - params.pair_channels if params.pair_channels else 3 * self.intervals, c)
        r = self.resolution
        # A voxel's attention score is a linear function of its lifted features, so it is the
        # lifted score of the map: scored in 2D, at h*w rather than R^3 points per view.
        self.score = nn.Conv2d(c, 1, 1) if "attention" in self.fusion else None
        # Each statistic's channels in the fused volume, in the order of `fusion`.
        widths = [{"pairs": pairs, "variance": 1}.get(s, c + self.intervals) for s in self.fusion]
        starts = [sum(widths[:i]) for i in range(len(widths))]
        self.columns = {s: range(a, a + w) for s, a, w in zip(self.fusion, starts, widths)}
        stacked = sum(widths)
        self.project = Conv3d(stacked, params.channels, 1) if params.channels else None
        self.out_spec = FeatureSpec("volume", params.channels or stacked, (r,))

    def cameras_of(self, features: torch.Tensor, views: tuple[str, ...],
                   cameras: Optional[torch.Tensor]) -> torch.Tensor:
        """The batch's cameras ``[B, V, D]``, or the conventions' table for the five views."""
        b, v = features.shape[:2]
        if cameras is None:
            return table_cameras(views, 1, b).to(features.device)
        if tuple(cameras.shape) != (b, v, CAMERA_DIM):
            raise ShapeError(f"fuser 'lift': cameras must be [B, V, {CAMERA_DIM}] = [{b}, {v}, {CAMERA_DIM}] for "
                             f"these features, got {list(cameras.shape)}")
        return cameras

    def lifted(self, features: torch.Tensor, cameras: torch.Tensor) -> list[torch.Tensor]:
        """Per-view maps ``[B, V, C, h, w]`` to each view's volume ``[B, C, R', R', R']`` (for the five
        views a strided view of its map, no ``R'^3`` copy)."""
        return [lift_through(features[:, i], cameras[:, i], self.resolution, self.sampling)
                for i in range(features.shape[1])]

    def lift(self, features: torch.Tensor, views: tuple[str, ...],
             cameras: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Per-view maps ``[B, V, C, h, w]`` to per-view volumes ``[B, V, C, R', R', R']`` (to inspect them)."""
        return torch.stack(self.lifted(features, self.cameras_of(features, tuple(views), cameras)), dim=1)

    def forward(self, features: torch.Tensor, views: tuple[str, ...],
                cameras: Optional[torch.Tensor] = None) -> FusionOutput:
        if not self.any_views and tuple(views) != self.views:
            raise ShapeError(
                "fuser 'lift': fusion 'pairs' has channels for each pair of the pipeline's views, so it "
                f"needs those views in that order ({', '.join(self.views)}), got {', '.join(views)}"
            )
        cameras = self.cameras_of(features, tuple(views), cameras)
        volumes = self.lifted(features, cameras)
        groups, aux = [volumes], None
        if self.intervals:
            aux = self.ray_maps(features, cameras)
            hit = torch.sigmoid(aux["hit"])
            # Fused beside the features rather than concatenated to them: no second copy of the
            # per-view volumes, and the same channels (each statistic's features, then its carving).
            groups.append([
                interval_through(hit[:, i], aux["near"][:, i], aux["far"][:, i], cameras[:, i], self.resolution,
                                 self.sharpness)[:, None]
                for i in range(len(views))
            ])
        parts, weights = [], None  # (statistics, their volume [B, k, R', R', R'])
        if self.reduced:
            volumes = [v for group in groups for v in group]
            parts.append((self.reduced, _ViewStatistics.apply(self.reduced, len(groups), *volumes)))
        if "attention" in self.fusion:
            score = self.score(features.flatten(0, 1)).unflatten(0, features.shape[:2])
            weights = torch.stack(self.lifted(score, cameras), dim=1).softmax(dim=1)  # [B, V, 1, R', R', R']
            parts.append(
                (
                    ("attention",),
                    torch.cat([sum(w * v for w, v in zip(weights.unbind(1), group)) for group in groups], dim=1),
                )
            )
        if "pairs" in self.fusion:
            parts.append((("pairs",), _pairwise_distances(self.lifted(features[:, :, self.compared], cameras))))
        if "variance" in self.fusion:
            parts.append((("variance",), _variance(self.lifted(features[:, :, self.compared], cameras))))
        fused = self.projected(parts) if self.project is not None else self.concatenated(parts)
        return FusionOutput(fused, weights.squeeze(2) if weights is not None else None, aux)

    def projected(self, parts: list[tuple[tuple[str, ...], torch.Tensor]]) -> torch.Tensor:
        """The 1x1x1 projection of the statistics, as a sum of matrix products of each part with
        its columns of the weight: no concatenated copy of the statistics, nor one in oneDNN's
        channels-last layout (the two took 46 ms of a 450 ms training step in a one-off
        torch.profiler run of recon_lift_cpu at batch 4 on two threads)."""
        weight = self.project.weight.flatten(1)
        out = None
        for statistics, volume in parts:
            columns = [i for s in statistics for i in self.columns[s]]
            # bmm, not matmul: matmul folds the batch into the rows of one product, a transposed copy.
            term = torch.bmm(weight[:, columns].expand(volume.shape[0], -1, -1), volume.flatten(2))
            out = term if out is None else out + term
        out = out + self.project.bias[:, None]
        return out.unflatten(2, parts[0][1].shape[2:])

    def concatenated(self, parts: list[tuple[tuple[str, ...], torch.Tensor]]) -> torch.Tensor:
        """The statistics as channels, in the order of ``fusion``."""
        by_statistic = {}
        for statistics, volume in parts:
            by_statistic.update(zip(statistics, volume.split([len(self.columns[s]) for s in statistics], dim=1)))
        return (
            torch.cat([by_statistic[s] for s in self.fusion], dim=1)
            if len(by_statistic) > 1
            else by_statistic[self.fusion[0]]
        )

    def bound(self, out: FusionOutput, resolution: int) -> Optional[torch.Tensor]:
        """With ``inside_hull``, the hull of the views' predicted silhouettes at the output's side, as
        logits: per voxel the lowest of its views' hit logits (a sigmoid's minimum is the sigmoid of
        the minimum), or with ``hull_misses: N`` the (N+1)-th lowest. The hit maps learn from the
        model's loss through it as well as from their own."""
        if not self.inside_hull:
            return None
        hit, cameras = out.aux["hit"], out.aux["cameras"]
        seen = [lift_through(hit[:, i, None], cameras[:, i], resolution)[:, 0] for i in range(hit.shape[1])]
        forgiven = min(self.hull_misses, len(seen) - 1)
        if forgiven:
            return torch.stack(seen, dim=1).kthvalue(forgiven + 1, dim=1).values
        hull = seen[0]
        for view in seen[1:]:
            hull = torch.minimum(hull, view)
        return hull

    def ray_maps(self, features: torch.Tensor, cameras: torch.Tensor) -> dict[str, Any]:
        """Channels 0-2 at the pixels of the views' rays ``[B, V, h, w]`` (the grid's for the five
        views): hit logits, entry and exit depths, the depths read as fractions of the predicted
        hull's span along each ray, counted from its ends (the span is a constant there: the
        silhouettes learn from their own loss, not through the hull); with ``exits: opposite``,
        channel 2 goes unread where a view looks back."""
        # The table's names where every camera is a view of the table: the exact axis-aligned rays.
        names = [table_view(cameras[:, i]) for i in range(cameras.shape[1])]
        table = tuple(names) if all(names) else None
        head = features[:, :, :3].float()
        if table is not None:
            head = resample_maps(head, self.resolution, self.sampling)
        with torch.no_grad():
            _, low, high = hull_rays(head[:, :, 0] > 0, cameras, self.resolution, views=table)
        span = high - low
        near = low + span * (head[:, :, 1] + _CARVED_AT_ZERO)
        far = high - span * (head[:, :, 2] + _CARVED_AT_ZERO)
        if self.exits == "opposite" and table is not None:
            # The opposite view's ray depths run the other way: its entry at depth d is an exit at 1 - d.
            opposites = [opposite_view(name, table) for name in table]
            far = torch.stack(
                [far[:, i] if o is None else 1 - as_seen_from(near[:, table.index(o)], o, name)
                 for i, (name, o) in enumerate(zip(table, opposites))],
                dim=1,
            )
        return {"hit": head[:, :, 0], "near": near, "far": far, "cameras": cameras}

    def auxiliary_losses(self, aux: dict[str, Any], target: torch.Tensor) -> dict[str, torch.Tensor]:
        """Each view's hit (BCE) and entry and exit depths (L1 in depth fractions, where the ray hits)
        against the target's rays at the lifted resolution, where a voxel is occupied if any of
        the target's voxels inside it is (so the intervals never carve into the object)."""
        grids = target.float()
        if grids.shape[-1] != self.resolution:
            grids = F.adaptive_max_pool3d(grids[:, None], self.resolution)[:, 0]
        hit_loss = depth_loss = 0.0
        cameras, v = aux["cameras"], aux["hit"].shape[1]
        for i in range(v):
            hit, near, far = rays_of_grid(grids > 0.5, cameras[:, i], *aux["hit"].shape[-2:])
            hit_loss = hit_loss + F.binary_cross_entropy_with_logits(aux["hit"][:, i], hit.float())
            error = (aux["near"][:, i] - near).abs() + (aux["far"][:, i] - far).abs()
            depth_loss = depth_loss + (error * hit).sum() / hit.sum().clamp(min=1)
        w = self.interval_weight
        return {"interval_hit": w * hit_loss / v, "interval_depth": w * depth_loss / v}


def _variance(views: list[torch.Tensor]) -> torch.Tensor:
    """Each view's ``[B, C, ...]`` to ``[B, 1, ...]``: per voxel the views' variance of the features,
    averaged over the channels. Photo-consistency as :func:`_pairwise_distances` reads it (their mean
    over pairs is ``2 V / (V - 1)`` times this), in one channel whatever the number of views."""
    total = squares = None
    for v in views:
        v = v.float()
        total = v if total is None else total + v
        squares = v * v if squares is None else squares + v * v
    mean = total / len(views)
    return (squares / len(views) - mean * mean).clamp(min=0).mean(dim=1, keepdim=True)


def _pairwise_distances(views: list[torch.Tensor]) -> torch.Tensor:
    """Each view's ``[B, C, ...]`` to ``[B, V(V-1)/2, ...]``: per voxel, each pair of views' mean squared
    difference of features. A diffusely lit, textured surface looks alike in the views that see
    it, so a voxel where two views' features agree is likely on the surface both see: the cue of
    photo-consistency (voxel colouring), which the per-view statistics above cannot express."""
    return torch.stack([(a - b).pow(2).mean(dim=1) for i, a in enumerate(views) for b in views[i + 1 :]], dim=1)


class _ViewStatistics(torch.autograd.Function):
    """Per voxel, the minimum, maximum and mean over views of each group of per-view volumes
    ``[B, C_g, ...]``, as ``[B, S * sum(C_g), ...]``: statistic by statistic, group by group.

    Autograd's way, stacking the views and reducing over them, copies the lifted maps into a
    ``[B, V, C, ...]`` tensor, and backward fills and scatters into another of that size; here
    forward reduces view by view into one buffer, and backward gives each view its share of the
    mean and the gradient of the voxels where it is the minimum (maximum). Where several views
    tie, each of them gets it (``torch.min`` picks one). Measured once on a batch of the posed
    dataset through the trained recon_lift_cpu: views tie at 32% of the voxels in the carving's
    minimum and 3% in the features' (the image's colours, which reach no parameter), and the
    gradients of the 8 learned channels, the rays' included, agreed with autograd's to 1e-5 of
    their largest. The inputs may be strided views of maps, which autograd then sums along depth.
    """

    @staticmethod
    def forward(ctx, statistics: tuple[str, ...], n_groups: int, *volumes: torch.Tensor) -> torch.Tensor:
        groups = _split_groups(volumes, n_groups)
        widths = [group[0].shape[1] for group in groups]
        first = volumes[0]
        out = first.new_empty(first.shape[0], len(statistics), sum(widths), *first.shape[2:])
        for s, name in enumerate(statistics):
            for group, slot in zip(groups, _slots(out[:, s], widths)):
                slot.copy_(group[0])
                for volume in group[1:]:
                    if name == "mean":
                        slot.add_(volume)
                    else:
                        (torch.minimum if name == "min" else torch.maximum)(slot, volume, out=slot)
                if name == "mean":
                    slot.div_(len(group))
        ctx.statistics, ctx.n_groups = statistics, n_groups
        ctx.save_for_backward(out, *volumes)
        return out.flatten(1, 2)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        out, *volumes = ctx.saved_tensors
        groups = _split_groups(volumes, ctx.n_groups)
        widths = [group[0].shape[1] for group in groups]
        grad = grad.reshape(out.shape)
        grads: list[torch.Tensor] = []
        for g, group in enumerate(groups):
            views: list[Optional[torch.Tensor]] = [None] * len(group)
            for s, name in enumerate(ctx.statistics):
                slot_grad = _slots(grad[:, s], widths)[g]
                if name == "mean":
                    share = slot_grad / len(group)
                    views = [share.clone() if v is None else v.add_(share) for v in views]
                    continue
                result, zero = _slots(out[:, s], widths)[g], slot_grad.new_zeros(())
                for i in range(len(group)):
                    part = torch.where(group[i] == result, slot_grad, zero)
                    views[i] = part if views[i] is None else views[i].add_(part)
            grads += views
        return (None, None, *grads)


def _split_groups(volumes: tuple[torch.Tensor, ...], n_groups: int) -> list[tuple[torch.Tensor, ...]]:
    v = len(volumes) // n_groups
    return [volumes[g * v : (g + 1) * v] for g in range(n_groups)]


def _slots(statistic: torch.Tensor, widths: list[int]) -> list[torch.Tensor]:
    return list(statistic.split(widths, dim=1))


@hookimpl
def recon_stages():
    return [LiftFuser]
