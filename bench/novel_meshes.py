"""32 meshes of eight kinds that are none of the synthetic generator's eight, made with trimesh's creation
functions, as OBJ, STL, PLY and GLB in one sub-folder per kind: a test set of objects a model of the
synthetic kinds has never seen (docs/meshes.md, the benchmark; bench/meshes.sh runs it).

    python bench/novel_meshes.py OUT

Kinds: thin and fat tori, capsules, square and hexagonal frames (annuli of 4 and 6 sections), tables (a
top and four legs), snowmen (three stacked spheres), L-shapes (two overlapping boxes), blobs
(icospheres deformed by smooth noise) and vases (revolved profiles). The same files every run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh
from trimesh.creation import annulus, box, capsule, icosphere, revolve, torus

FORMATS = (".obj", ".stl", ".ply", ".glb")


def moved(mesh: trimesh.Trimesh, offset) -> trimesh.Trimesh:
    return mesh.apply_translation(offset)


def table(width: float, depth: float, height: float, leg: float) -> trimesh.Trimesh:
    top = moved(box((width, depth, 0.1 * height)), [0, 0, 0.45 * height])
    legs = [moved(box((leg, leg, 0.9 * height)), [sx * (width / 2 - leg), sy * (depth / 2 - leg), 0])
            for sx in (-1, 1) for sy in (-1, 1)]
    return trimesh.util.concatenate([top, *legs])


def snowman(radii) -> trimesh.Trimesh:
    low, mid, high = radii
    return trimesh.util.concatenate([icosphere(3, radius=low), moved(icosphere(3, radius=mid), [0, 0, low + 0.7 * mid]),
                                     moved(icosphere(3, radius=high), [0, 0, low + 1.4 * mid + 0.7 * high])])


def lshape(length: float, height: float, thickness: float) -> trimesh.Trimesh:
    return trimesh.util.concatenate([moved(box((length, thickness, thickness)), [length / 2, 0, 0]),
                                     moved(box((thickness, thickness, height)), [0, 0, height / 2])])


def blob(seed: int, amplitude: float = 0.25) -> trimesh.Trimesh:
    sphere = icosphere(4)
    rng = np.random.default_rng(seed)
    waves = rng.normal(size=(3, 3))
    v = sphere.vertices
    bump = sum(np.sin(v @ waves[i] * (2 + i)) for i in range(3)) / 3
    sphere.vertices = v * (1 + amplitude * bump)[:, None] * rng.uniform(0.6, 1.3, 3)
    return sphere


def vase(seed: int) -> trimesh.Trimesh:
    rng = np.random.default_rng(seed)
    z = np.linspace(0, 2, 24)
    radius = 0.45 + 0.25 * np.sin(z * rng.uniform(1.5, 3.0) + rng.uniform(0, 3))
    return revolve(np.vstack([[0, 0], np.column_stack([radius, z]), [0, 2]]), sections=48)


KINDS = {
    "tori": [lambda: torus(1.0, 0.12), lambda: torus(1.0, 0.22), lambda: torus(0.6, 0.45),
             lambda: torus(1.0, 0.3, major_sections=24)],
    "capsules": [lambda: capsule(1.0, 0.3), lambda: capsule(2.0, 0.25), lambda: capsule(0.3, 0.5),
                 lambda: capsule(1.5, 0.6)],
    "frames": [lambda: annulus(0.6, 1.0, 0.3, sections=4), lambda: annulus(0.3, 1.0, 0.8, sections=4),
               lambda: annulus(0.8, 1.0, 0.2, sections=6), lambda: annulus(0.5, 1.0, 1.5, sections=4)],
    "tables": [lambda: table(1.0, 0.6, 0.7, 0.08), lambda: table(1.2, 1.2, 0.5, 0.12),
               lambda: table(0.8, 0.4, 1.0, 0.06), lambda: table(1.5, 0.8, 0.8, 0.15)],
    "snowmen": [lambda: snowman((0.5, 0.35, 0.22)), lambda: snowman((0.4, 0.4, 0.4)),
                lambda: snowman((0.6, 0.3, 0.15)), lambda: snowman((0.45, 0.3, 0.3))],
    "lshapes": [lambda: lshape(1.0, 1.0, 0.25), lambda: lshape(1.5, 0.6, 0.3), lambda: lshape(0.8, 1.6, 0.2),
                lambda: lshape(1.0, 1.0, 0.5)],
    "blobs": [lambda i=i: blob(i) for i in range(4)],
    "vases": [lambda i=i: vase(i) for i in range(4)],
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="the folder to write the meshes into (a sub-folder per kind)")
    out = parser.parse_args().out
    for kind, makers in KINDS.items():
        (out / kind).mkdir(parents=True, exist_ok=True)
        for i, make in enumerate(makers):
            make().export(out / kind / f"{kind}_{i}{FORMATS[i % len(FORMATS)]}")
    print(f"{sum(map(len, KINDS.values()))} meshes of {len(KINDS)} kinds in {out}")


if __name__ == "__main__":
    main()
