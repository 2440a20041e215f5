"""Datasets in recon's own layout (docs/conventions.md): the ``synthetic`` and ``folder`` sources.

- ``synthetic``: generated at ``data.root`` or ``datasets/<hash of the data section>``;
- ``folder``: an existing dataset in that layout at ``params.root``; never generated.
"""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import ClassVar

from pydantic import Field

from recon.core import (
    DATASETS_DIR,
    MANIFEST,
    VIEW_NAMES,
    DataError,
    DatasetSource,
    DataSpec,
    MultiViewDataset,
    Params,
    PipelineError,
    data_hash,
    generate_dataset,
    hookimpl,
    read_manifest,
)


class _ConventionsLayout(DatasetSource):
    """What the synthetic and folder sources share: a dataset in the layout of docs/conventions.md."""

    def open(self, root: Path, split: str, augment: bool = False, load_points: bool = False):
        data = self.data
        draw = "named" if data.view_draw == "named" else "random" if augment else "first"
        return MultiViewDataset(
            root,
            split,
            views=data.views,
            augment=data.augment if augment else None,
            image_size=data.image_size,
            load_points=load_points,
            draw=draw,
            view_counts=data.train_views if augment else None,
        )

    def check(self, root: Path) -> dict:
        """The manifest of ``root``, refused when its grids or views do not fit the pipeline.

        Images of another size are fine: the dataset resizes them to ``data.image_size``.
        """
        manifest = read_manifest(root)
        want = self.data
        problems = []
        if manifest.get("resolution") != want.resolution:
            problems.append(
                f"its grids are {manifest.get('resolution')}^3, the pipeline's data.resolution is {want.resolution}"
            )
        held = manifest.get("views", list(VIEW_NAMES))
        if want.view_draw == "random":
            if list(want.views) != held[: len(want.views)]:
                problems.append(f"its views begin {', '.join(held[:len(want.views)])}; the pipeline's slots "
                                f"({', '.join(want.views)}) are named after the first of them")
        else:
            missing = [v for v in want.views if v not in held]
            if missing:
                problems.append(f"it has no {', '.join(missing)} view(s) (it has {', '.join(held)})")
        if problems:
            raise DataError(
                f"dataset {root} does not match the pipeline's data section: "
                + "; ".join(problems)
                + f". {self.fix_hint}; to make one that fits: {generate_command(want)}"
            )
        return manifest

    fix_hint: ClassVar[str] = ""


def generate_command(data: DataSpec, out: str = "DIR") -> str:
    """The ``recon data generate`` command that makes exactly the dataset ``data`` describes."""
    default = DataSpec()
    args = ["recon", "data", "generate", "--out", out, "--samples", data.samples, "--seed", data.seed,
            "--resolution", data.resolution, "--image-size", data.image_size, "--pose", data.pose]
    for field in ("views", "kinds", "points", "voxelizer"):
        value = getattr(data, field)
        if value != getattr(default, field):
            args += [f"--{field}", *(value if isinstance(value, list) else [value])]
    if data.split != default.split:
        args += ["--split", data.split.train, data.split.val, data.split.test]
    return shlex.join(map(str, args))


class SyntheticSource(_ConventionsLayout):
    name = "synthetic"
    summary = "shapes generated in recon's layout (docs/conventions.md) at data.root or datasets/<hash> (the default)"
    fix_hint = "Point --data at a dataset made with these settings, or leave --data out to generate one"

    def __init__(self, params: Params, data: DataSpec):
        super().__init__(params, data)
        others = [v for v in data.views if v not in VIEW_NAMES]
        if others and data.rig.type == "orthographic5":
            raise PipelineError(
                f"data.views names {', '.join(others)}, but the synthetic source's rig orthographic5 renders only "
                f"the conventions' views ({', '.join(VIEW_NAMES)}); set data.rig (r2n2, sphere) for views of its own"
            )

    def default_root(self) -> Path:
        # Two pipelines with the same data settings share one generated dataset; a change of any
        # setting that alters the samples gives a new folder instead of silently reusing the old one.
        return Path(self.data.root) if self.data.root is not None else DATASETS_DIR / data_hash(self.data)

    def prepare(self, root: Path, progress: bool = True) -> Path:
        if not (root / MANIFEST).is_file():
            generate_dataset(root, self.data, progress=progress)
        self.check(root)
        return root


class FolderParams(Params):
    root: Path = Field(
        description="a dataset folder in recon's layout (docs/conventions.md) (manifest.json, samples/<id>/)"
    )


class FolderSource(_ConventionsLayout):
    name = "folder"
    summary = "an existing dataset in recon's layout (docs/conventions.md) at params.root; never generated"
    Params = FolderParams
    fix_hint = "Point data.source.params.root at a dataset made with these settings"

    def default_root(self) -> Path:
        return Path(self.params.root)

    def prepare(self, root: Path, progress: bool = True) -> Path:
        if not (root / MANIFEST).is_file():
            raise DataError(
                f"{root / MANIFEST} is missing: the folder source reads an existing dataset in the "
                "docs/conventions.md layout and never generates one (use data.source.type: synthetic for that)"
            )
        self.check(root)
        return root


@hookimpl
def recon_stages():
    return [SyntheticSource, FolderSource]
