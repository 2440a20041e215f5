"""Meshes per second of `recon data generate --meshes` (docs/meshes.md): the whole call, reading every mesh,
starting the worker processes and writing every sample, into a temporary folder removed after; the
generator prints its writing pass alone.

    python bench/mesh_throughput.py MESHES [--workers K] [--resolution R] [--image-size PX] [--rig TYPE N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("meshes", type=Path, help="a folder of meshes (bench/novel_meshes.py makes one)")
    parser.add_argument("--workers", type=int, default=0, help="worker processes (0: in this one)")
    parser.add_argument("--resolution", type=int, default=32)
    parser.add_argument("--image-size", type=int, default=32)
    parser.add_argument("--rig", nargs=2, metavar=("TYPE", "N"), help="a perspective rig: r2n2 N or sphere N")
    args = parser.parse_args()
    from recon.core import generate_mesh_dataset

    settings = {"resolution": args.resolution, "image_size": args.image_size}
    if args.rig:
        kind, count = args.rig[0], int(args.rig[1])
        settings.update(rig={"type": kind, "views": count}, views=[f"{kind}_{i:02d}" for i in range(count)])
    with tempfile.TemporaryDirectory(prefix="recon-mesh-throughput-") as out:
        start = time.perf_counter()
        root = generate_mesh_dataset(Path(out) / "dataset", args.meshes, workers=args.workers, **settings)
        elapsed = time.perf_counter() - start
        count = len(list((root / "samples").iterdir()))
    print(f"{count} meshes in {elapsed:.1f} s: {count / elapsed:.2f} meshes/s with {args.workers} worker(s), "
          f"{args.resolution}^3, {args.image_size} px, rig {' '.join(args.rig or ['orthographic5'])}")


if __name__ == "__main__":
    main()
