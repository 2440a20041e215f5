"""A folder of the user's meshes: which files are meshes, their kinds, loading and repairing them.

Every file under the folder whose suffix is one of :data:`MESH_SUFFIXES` is a mesh; its kind is
the name of the sub-folder it is in (the first one under the folder), :data:`UNSORTED` for a file
directly in it. trimesh reads each one (a scene's meshes merged into one, placed by the scene's
transforms) and recon repairs what it can: vertices merged by position (a seam of texture
coordinates does not open a surface), degenerate and duplicate faces and infinite values dropped,
each closed part's faces oriented alike and outwards.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import trimesh

from ..contracts.errors import DataError

MESH_SUFFIXES: tuple[str, ...] = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
UNSORTED = "unsorted"

# trimesh logs each oddity of a file it reads; recon reports the ones that matter itself.
logging.getLogger("trimesh").setLevel(logging.ERROR)


@dataclass(frozen=True)
class MeshFile:
    """A mesh file: its ``name`` relative to the folder (with /), its kind and its sha256."""

    name: str
    kind: str
    sha256: str

    def to_json(self) -> dict:
        return {"file": self.name, "kind": self.kind, "sha256": self.sha256}


@dataclass(frozen=True)
class Repaired:
    """A mesh as recon uses it: ``vertices`` float64 ``[N, 3]``, ``faces`` ``[F, 3]``, and whether it
    is ``closed`` (every edge shared by exactly two faces, oriented alike), so it has an inside."""

    vertices: np.ndarray
    faces: np.ndarray
    closed: bool


class MeshFileError(ValueError):
    """A file that is no usable mesh: the reason is the message. The dataset skips the file."""


def find_mesh_files(folder: Path) -> list[Path]:
    """The mesh files under ``folder``, sorted by their path in it; refused when there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"{folder} is not a folder; expected a folder of meshes ({', '.join(MESH_SUFFIXES)}), "
                        "in sub-folders named by kind")
    found = sorted((p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES),
                   key=lambda p: p.relative_to(folder).as_posix())
    if not found:
        what = "is empty" if not any(folder.iterdir()) else "holds no mesh file"
        raise DataError(f"{folder} {what}; expected mesh files ({', '.join(MESH_SUFFIXES)}) in it, in sub-folders "
                        "named by their kind (e.g. chairs/a.obj, tables/b.glb)")
    return found


def mesh_file(folder: Path, path: Path) -> MeshFile:
    name = path.relative_to(folder).as_posix()
    parts = name.split("/")
    return MeshFile(name, parts[0] if len(parts) > 1 else UNSORTED, hashlib.sha256(path.read_bytes()).hexdigest())


def load_mesh(path: Path) -> Repaired:
    """The repaired mesh of ``path``; :class:`MeshFileError` says why a file is none."""
    kind = path.suffix.lower().lstrip(".").upper()
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except ImportError as e:
        # trimesh decodes a file that is neither its binary form nor UTF-8 text with an optional module.
        raise MeshFileError(f"not a {kind} file that trimesh reads (neither the binary form nor UTF-8 text)") from e
    except Exception as e:  # noqa: BLE001 (a reader fails in its own ways on a broken file; each is a reason)
        raise MeshFileError(f"not a {kind} file that trimesh reads ({type(e).__name__}: {e})") from e
    if not isinstance(mesh, trimesh.Trimesh) or not len(mesh.faces):
        raise MeshFileError("holds no faces")
    return repair(mesh)


def repair(mesh: trimesh.Trimesh) -> Repaired:
    faces = len(mesh.faces)
    mesh.remove_infinite_values()
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces() & mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if not len(mesh.faces):
        raise MeshFileError(f"holds no faces but degenerate or duplicate ones ({faces})")
    if np.ptp(mesh.vertices, axis=0).max() <= 0:
        raise MeshFileError("has no extent (all its vertices at one point)")
    closed = bool(mesh.is_watertight)
    if closed:
        # Each closed part outwards on its own: a part turned inside out is a common fault of exported
        # meshes, and a cavity (a part facing inwards inside another) is invisible in every view anyway.
        trimesh.repair.fix_normals(mesh, multibody=True)
        closed = bool(mesh.is_winding_consistent)
    return Repaired(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64), closed)


@dataclass(frozen=True)
class Surveyed:
    """What reading one file gave: the file, and its mesh's face count and closedness, or why it is skipped."""

    file: MeshFile
    faces: int = 0
    closed: bool = False
    skipped: Optional[str] = None


def survey(folder: Path, path: Path) -> Surveyed:
    """Read one file of ``folder`` as the dataset will (in a worker process: it returns no mesh)."""
    file = mesh_file(folder, path)
    try:
        mesh = load_mesh(path)
    except MeshFileError as e:
        return Surveyed(file, skipped=str(e))
    return Surveyed(file, len(mesh.faces), mesh.closed)
