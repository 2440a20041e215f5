"""How near the surface a prediction must be to reach an IoU: the true voxels of a pipeline's split against the
voxels of the same shapes moved by a fraction of a voxel, and how many pixels of the views a voxel spans.

    python bench/surface_tolerance.py --pipeline recon_lift_r2n2_cpu [--split test] [--set key=value ...]

The samples are rebuilt from the pipeline's data settings (seed and index, as the generator draws them; no
dataset on disk is read) and voxelised as the generator does (``exact``: a voxel is occupied when its centre is
inside). For each distance d, in voxels:

- shifted: the whole shape moved d along a random direction (its own per sample): half its surface moves
  outwards and half inwards, and the shape stays the same;
- grown / shrunk: the surface offset d outwards or inwards along the shape's signed distance (where a solid's
  distance is a bound rather than exact, an offset by a little more than d).

Each line is the mean IoU over the split, which is what a prediction whose every surface lies d from the true
one would score. The last line gives the pixels a voxel spans at the object's centre in the rig's views (one
voxel along each camera's x axis), which for the five orthographic views is image_size / resolution.
"""

from __future__ import annotations

import argparse

import numpy as np

from recon.core import ReconError, load_pipeline
from recon.core.contracts.geometry import voxel_centres
from recon.core.data.generator import Settings, manifest_for, posed_shape
from recon.core.data.pose import Pose
from recon.core.data.rigs import rig_cameras
from recon.core.data.voxelize import voxelize_exact
from recon.core.evaluation.metrics import iou

DISTANCES = (0.1, 0.25, 1 / 3, 0.5, 0.75, 1.0)  # voxels
DIRECTION_STREAM = 7  # each sample's shift direction: a stream apart from the generator's own draws


def voxel_pixels(settings: Settings, index: int, pose: Pose) -> list[float]:
    cameras = rig_cameras(settings.rig, settings.views, settings.image_size, settings.seed, index)
    if cameras is None:
        return [settings.image_size / settings.resolution]
    out = []
    for camera in cameras.values():
        ends = np.stack([pose.translation, pose.translation + camera.R[0] / settings.resolution])
        pixels, _ = camera.project(ends)
        out.append(float(np.linalg.norm(pixels[1] - pixels[0])))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pipeline", required=True, help="a pipeline name or file (its data settings are used)")
    parser.add_argument("--split", default="test", choices=("train", "val", "test"))
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    try:
        spec = load_pipeline(args.pipeline, args.overrides).data
    except ReconError as e:
        parser.error(str(e))  # exits 2
    settings = Settings.of(spec)
    if settings.voxelizer != "exact":
        parser.error(f"the pipeline voxelises with {settings.voxelizer!r}; this measures the 'exact' voxeliser")
    resolution = settings.resolution
    centres = voxel_centres(resolution)
    ids = manifest_for(spec)["split"][args.split]
    scores = {(how, d): [] for how in ("shifted", "grown", "shrunk") for d in DISTANCES}
    pixels = []
    for sid in ids:
        index = int(sid)
        _, shape, _, pose = posed_shape(settings, index)
        distance = shape.sdf(pose.to_local(centres))
        truth = distance <= 0
        direction = np.random.default_rng([settings.seed, index, DIRECTION_STREAM]).normal(size=3)
        direction /= np.linalg.norm(direction)
        for d in DISTANCES:
            moved = Pose(pose.quaternion, pose.scale, pose.translation + d / resolution * direction)
            scores[("shifted", d)].append(iou(voxelize_exact(shape, moved, resolution), truth)[0])
            local = d / (resolution * pose.scale)
            scores[("grown", d)].append(iou(distance <= local, truth)[0])
            scores[("shrunk", d)].append(iou(distance <= -local, truth)[0])
        pixels += voxel_pixels(settings, index, pose)
    print(f"{args.pipeline}: {len(ids)} {args.split} samples at {resolution}^3, views of {settings.image_size} px")
    print("distance (voxels)  " + "  ".join(f"{d:5.2f}" for d in DISTANCES))
    for how in ("shifted", "grown", "shrunk"):
        print(f"IoU {how:<14} " + "  ".join(f"{np.mean(scores[(how, d)]):5.3f}" for d in DISTANCES))
    print(f"pixels a voxel spans: median {np.median(pixels):.2f} (from {min(pixels):.2f} to {max(pixels):.2f})")


if __name__ == "__main__":
    main()
