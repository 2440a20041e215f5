"""Writing a reconstruction in the formats a person asks for, with the writers of the outputs wing.

One folder per sample; the file names are fixed (the server serves only these names):

- ``npy``: ``voxels.npy`` (bool ``[R, R, R]``, ``[x, y, z]``) and ``probabilities.npy`` (float32)
- ``binvox``: ``model.binvox``, placed on the unit cube ``[-0.5, 0.5]^3`` of docs/conventions.md
- ``obj``, ``ply``, ``stl``: ``model.<ext>``, the blocky exposed-faces mesh or a smooth
  marching-cubes mesh of the same occupancy (so every format shows the same object)
- ``html``: ``voxel_reconstruction.html``, the input views beside the interactive 3D grid
- always: ``fusion_weights.json`` (weight per view) and ``reconstruction.json`` (threshold,
  views, what preprocessing did, the files written)
"""

from __future__ import annotations

import base64
import html
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Sequence

import cv2
import numpy as np

from ..contracts.errors import DataError, ReconError
from ..outputs.binvox import write_binvox
from ..outputs.mesh import export_mesh, exposed_faces_mesh, marching_cubes_mesh
from ..outputs.viewer import voxel_figure, write_html

if TYPE_CHECKING:
    from .pipeline import Reconstruction

FORMATS: tuple[str, ...] = ("npy", "binvox", "obj", "ply", "stl", "html")
MESH_FORMATS = ("obj", "ply", "stl")
Mesh = Literal["blocky", "smooth"]

HTML_FILE = "voxel_reconstruction.html"
WEIGHTS_FILE = "fusion_weights.json"
SUMMARY_FILE = "reconstruction.json"
OUTPUT_FILES: frozenset[str] = frozenset(
    {"voxels.npy", "probabilities.npy", "model.binvox", HTML_FILE, WEIGHTS_FILE, SUMMARY_FILE}
    | {f"model.{ext}" for ext in MESH_FORMATS}
)


class OutputFolderError(ReconError):
    """An output folder recon cannot write into."""


def check_output_folder(folder: Path, option: str = "--out") -> Path:
    """``folder`` if it is, or can be made, a writable folder: checked before any work is done,
    and nothing is created."""
    folder = Path(folder)
    existing = next(p for p in (folder, *folder.parents) if p.exists())
    if not existing.is_dir():
        where = "is a file" if existing == folder else f"lies under {existing}, which is a file"
        raise OutputFolderError(f"{option} {folder} {where}; expected a folder (made when missing)")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputFolderError(
            f"{option} {folder}: {existing} is not writable by this user; choose a folder you can write to"
        )
    return folder


def check_outputs_replaceable(folder: Path) -> Path:
    """``folder`` unless it holds files of the output names that no reconstruction of recon's
    wrote (its ``reconstruction.json`` lists what it wrote): writing would replace them."""
    try:
        written = json.loads((Path(folder) / SUMMARY_FILE).read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError):
        written = []
    foreign = sorted(name for name in OUTPUT_FILES if (Path(folder) / name).exists() and name not in written)
    if foreign:
        raise OutputFolderError(
            f"{folder} holds {', '.join(foreign)}, which recon did not write and a reconstruction there would "
            "replace; choose another --out"
        )
    return Path(folder)


def parse_formats(text: str) -> tuple[str, ...]:
    """``"npy,obj"`` to ``("npy", "obj")``; ``"all"`` to every format; unknown names are errors."""
    names = tuple(dict.fromkeys(f.strip().lower() for f in text.split(",") if f.strip()))
    if names == ("all",):
        return FORMATS
    bad = [f for f in names if f not in FORMATS]
    if bad or not names:
        raise DataError(f"unknown output format {bad[0] if bad else text!r}; choose from {', '.join(FORMATS)} or all")
    return names


def _png_data_uri(rgb: np.ndarray) -> str:
    _, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return "data:image/png;base64," + base64.b64encode(png.tobytes()).decode("ascii")


def _views_panel(rec: "Reconstruction") -> str:
    cells = []
    for view in rec.views:
        weight = "" if rec.weights is None else f" &middot; weight {rec.weights[view]:.3f}"
        notes = "; ".join(rec.images[view].notes) or "used as given"
        cells.append(
            f'<figure style="margin:0 0 12px 0"><img src="{_png_data_uri(rec.images[view].rgb)}" width="128" '
            f'height="128" style="image-rendering:pixelated;border:1px solid #ccc" alt="{view}">'
            f"<figcaption><b>{view}</b>{weight}<br><small>{html.escape(notes)}</small></figcaption></figure>"
        )
    return '<div style="width:200px;flex:none;font-family:sans-serif">' + "".join(cells) + "</div>"


def write_page(rec: "Reconstruction", path: Path) -> None:
    """The input views (as the model saw them) beside the interactive 3D grid, opening offline."""
    occupied = int(rec.occupancy.sum())
    title = f"{rec.name}: {occupied} voxels occupied at p >= {rec.threshold:g}"
    figure = voxel_figure({"reconstruction": rec.occupancy}, title=title)
    write_html(
        ['<div style="display:flex;gap:16px;align-items:flex-start">', _views_panel(rec),
         '<div style="flex:1;min-width:0">', figure, "</div></div>"],
        path, title=f"recon: {rec.name}",
    )


def summary(rec: "Reconstruction", files: Sequence[str]) -> dict:
    return {
        "name": rec.name, "views": list(rec.views), "threshold": rec.threshold,
        "resolution": int(rec.occupancy.shape[0]), "occupied_voxels": int(rec.occupancy.sum()),
        "fusion_weights": rec.weights, "preprocessing": rec.notes, "ignored_views": list(rec.ignored),
        "files": sorted(files),
    }


def write_outputs(
    rec: "Reconstruction", out: Path, formats: Sequence[str] = FORMATS, mesh: Mesh = "blocky"
) -> list[str]:
    """Write ``rec`` into the folder ``out`` (created); returns the names of the files written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if "npy" in formats:
        np.save(out / "voxels.npy", np.ascontiguousarray(rec.occupancy, dtype=bool))
        np.save(out / "probabilities.npy", np.ascontiguousarray(rec.probabilities, dtype=np.float32))
        written += ["voxels.npy", "probabilities.npy"]
    if "binvox" in formats:
        write_binvox(out / "model.binvox", rec.occupancy, translate=(-0.5, -0.5, -0.5), scale=1.0)
        written.append("model.binvox")
    wanted_meshes = [ext for ext in MESH_FORMATS if ext in formats]
    if wanted_meshes:
        grid = rec.occupancy
        vertices, faces = exposed_faces_mesh(grid) if mesh == "blocky" else marching_cubes_mesh(grid.astype(np.float32))
        for ext in wanted_meshes:
            export_mesh(out / f"model.{ext}", vertices, faces)
            written.append(f"model.{ext}")
    if "html" in formats:
        write_page(rec, out / HTML_FILE)
        written.append(HTML_FILE)
    (out / WEIGHTS_FILE).write_text(json.dumps(rec.weights, indent=2) + "\n")
    written.append(WEIGHTS_FILE)
    written.append(SUMMARY_FILE)
    (out / SUMMARY_FILE).write_text(json.dumps(summary(rec, written), indent=2) + "\n")
    return written
