"""How well recon's R2N2 cameras and voxel mapping fit real R2N2 files: per model, the silhouette IoU
of the real voxels projected through recon's camera of each rendering against that rendering's
alpha mask, then the mean.

    python bench/r2n2_cameras.py DIR              # DIR: folders of models, each with model.binvox and
                                                  # rendering/00.png..23.png + rendering_metadata.txt
    python bench/r2n2_cameras.py DIR --fit        # also search the distance factor (the lens is Blender's)

The files are ShapeNet data under research-only terms: read them where you have them (the 3D-R2N2
release, or the seven models of github.com/piaomz/Pix2Vox_Keras's essay/ folder); nothing of them
belongs in this repository.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from recon.core import R2N2_DISTANCE, R2N2_FOCAL, r2n2_metadata_camera, read_binvox
from recon.plugins.datasets.r2n2_shapenet import to_conventions

SUB = 4  # each voxel as SUB^3 points, so the projected silhouette has no holes between voxel centres


def voxel_points(grid: np.ndarray) -> np.ndarray:
    """World points (unit cube) filling the occupied voxels, SUB^3 per voxel."""
    r = grid.shape[0]
    offsets = (np.arange(SUB) + 0.5) / SUB
    sub = np.stack(np.meshgrid(offsets, offsets, offsets, indexing="ij"), axis=-1).reshape(-1, 3)
    occupied = np.argwhere(grid)
    return ((occupied[:, None, :] + sub[None]) / r - 0.5).reshape(-1, 3)


def silhouette(points: np.ndarray, camera) -> np.ndarray:
    uv, z = camera.project(points)
    cols, rows = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    keep = (z > 0) & (cols >= 0) & (cols < camera.width) & (rows >= 0) & (rows < camera.height)
    image = np.zeros((camera.height, camera.width), bool)
    image[rows[keep], cols[keep]] = True
    return image


def model_folders(root: Path) -> list[Path]:
    """Every folder under ``root`` with a model.binvox and its renderings (in rendering/ or beside it)."""
    return sorted(p.parent for p in root.rglob("model.binvox")
                  if (p.parent / "rendering" / "rendering_metadata.txt").is_file()
                  or (p.parent / "rendering_metadata.txt").is_file())


def model_ious(folder: Path, distance: float, focal: float) -> list[float]:
    renderings = folder / "rendering" if (folder / "rendering").is_dir() else folder
    box = read_binvox(folder / "model.binvox")
    points = voxel_points(to_conventions(box.voxels))
    ious = []
    for i, line in enumerate((renderings / "rendering_metadata.txt").read_text().split("\n")):
        if not line.strip():
            continue
        rgba = cv2.imread(str(renderings / f"{i:02d}.png"), cv2.IMREAD_UNCHANGED)
        camera = r2n2_metadata_camera(line, box.scale, rgba.shape[1], distance=distance, focal=focal)
        mask, projected = rgba[..., 3] > 0, silhouette(points, camera)
        ious.append(float((mask & projected).sum() / max((mask | projected).sum(), 1)))
    return ious


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dir", type=Path, help="a folder of R2N2 models (searched recursively)")
    parser.add_argument("--fit", action="store_true", help="also search the distance factor that fits best")
    args = parser.parse_args(argv)
    folders = model_folders(args.dir)
    if not folders:
        parser.error(f"no model.binvox with its renderings under {args.dir}")
    if args.fit:
        fits = {d: np.mean([np.mean(model_ious(m, d, R2N2_FOCAL)) for m in folders])
                for d in np.arange(1.7, 2.01, 0.025)}
        print("distance factor: mean silhouette IoU  " + "  ".join(f"{d:.3f}: {v:.3f}" for d, v in fits.items()))
        print(f"best fit: distance factor {max(fits, key=fits.get):.3f} (recon uses {R2N2_DISTANCE})")
    means = []
    for folder in folders:
        ious = model_ious(folder, R2N2_DISTANCE, R2N2_FOCAL)
        means.append(np.mean(ious))
        print(f"{folder.name:<12} {len(ious)} renderings  silhouette IoU {means[-1]:.3f} "
              f"(min {min(ious):.3f}, max {max(ious):.3f})")
    print(f"mean silhouette IoU {np.mean(means):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
