"""Dataset sources: the ``dataset`` stage, a plugin per kind of data a pipeline can read.

A pipeline's ``data.source`` names one (``{type, params}``, validated through the registry as the
model stages are). A source knows where its data lives by default, makes sure it is there and fits
the pipeline (generating it, for the synthetic source), and opens a split as a torch ``Dataset``
whose items follow the batch contract of :func:`recon.core.data.collate_views`. Built in:

- ``synthetic``: generated in the CONVENTIONS.md layout at ``data.root`` or ``datasets/<hash>``;
- ``folder``: an existing dataset in that layout at ``params.root``; never generated.

A third party adds one by deriving from :class:`DatasetSource` and returning it from the
``recon_stages`` hook, as ``recon.plugins.datasets.r2n2_shapenet`` does.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, ClassVar, Optional

from pydantic import Field

from recon.core.errors import DataError, PipelineError
from recon.core.geometry import VIEW_NAMES
from recon.core.model.stages import Params, Stage
from recon.core.registry.hookspecs import hookimpl
from recon.core.data import layout
from recon.core.data.spec import DataSpec

DATASETS_DIR = Path("datasets")

# Fields that say where, how fast, how augmented or by which source the data is read, not what the
# synthetic samples hold. ``source`` is among them so that datasets generated before sources were
# plugins keep their folder name.
_NOT_CONTENT = {"root", "num_workers", "augment", "source"}


def data_hash(data: DataSpec) -> str:
    content = {k: v for k, v in data.model_dump(mode="json").items() if k not in _NOT_CONTENT}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:12]


class DatasetSource(Stage):
    """Where a pipeline's samples come from.

    Built as ``cls(params, data)`` with the pipeline's whole ``data`` section (views, image size,
    resolution, augmentation), the way model stages get a :class:`BuildContext`.
    """

    stage = "dataset"

    def __init__(self, params: Params, data: DataSpec):
        self.params = params
        self.data = data

    @classmethod
    def view_names(cls, params: Params) -> Optional[tuple[str, ...]]:
        """The view names this source gives, in order, when they are its own; ``None``: any of the
        five views of CONVENTIONS.md that its datasets hold."""
        return None

    def default_root(self) -> Path:  # pragma: no cover - abstract
        """The dataset folder when neither ``--data`` nor ``data.root`` names one."""
        raise NotImplementedError

    def prepare(self, root: Path, progress: bool = True) -> Path:  # pragma: no cover - abstract
        """Make sure the data is at ``root`` and fits the pipeline; a :class:`DataError` says what is wrong."""
        raise NotImplementedError

    def open(self, root: Path, split: str, augment: bool = False, load_points: bool = False) -> Any:  # pragma: no cover
        """One split (train, val or test) as a torch ``Dataset`` of items in the batch contract."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{self.name}({self.params!r})"


def build_source(data: DataSpec) -> DatasetSource:
    """The source plugin of a pipeline's ``data`` section."""
    from recon.core.model.builder import build_stage

    return build_stage("dataset", data.source, data)


class _ConventionsLayout(DatasetSource):
    """What the synthetic and folder sources share: a dataset in the layout of CONVENTIONS.md."""

    def __init__(self, params: Params, data: DataSpec):
        super().__init__(params, data)
        others = [v for v in data.views if v not in VIEW_NAMES]
        if others:
            raise PipelineError(f"data.views names {', '.join(others)}, but data.source '{self.name}' holds only the "
                                f"views of CONVENTIONS.md ({', '.join(VIEW_NAMES)}); a dataset's own views need its source")

    def open(self, root: Path, split: str, augment: bool = False, load_points: bool = False):
        from recon.core.data.dataset import MultiViewDataset

        data = self.data
        return MultiViewDataset(root, split, views=data.views, augment=data.augment if augment else None,
                                image_size=data.image_size, load_points=load_points)

    def check(self, root: Path) -> dict:
        """The manifest of ``root``, refused when its grids or views do not fit the pipeline.

        Images of another size are fine: the dataset resizes them to ``data.image_size``.
        """
        manifest = layout.read_manifest(root)
        want = self.data
        problems = []
        if manifest.get("resolution") != want.resolution:
            problems.append(f"its grids are {manifest.get('resolution')}^3, the pipeline's data.resolution is {want.resolution}")
        missing = [v for v in want.views if v not in manifest.get("views", want.views)]
        if missing:
            problems.append(f"it has no {', '.join(missing)} view(s) (it has {', '.join(manifest['views'])})")
        if problems:
            raise DataError(f"dataset {root} does not match the pipeline's data section: " + "; ".join(problems)
                            + f". {self.fix_hint}")
        return manifest

    fix_hint: ClassVar[str] = ""


class SyntheticSource(_ConventionsLayout):
    name = "synthetic"
    summary = "shapes generated in the CONVENTIONS.md layout at data.root or datasets/<hash> (the default)"
    fix_hint = "Point --data at a dataset made with these settings, or leave --data out to generate one"

    def default_root(self) -> Path:
        # Two pipelines with the same data settings share one generated dataset; a change of any
        # setting that alters the samples gives a new folder instead of silently reusing the old one.
        return Path(self.data.root) if self.data.root is not None else DATASETS_DIR / data_hash(self.data)

    def prepare(self, root: Path, progress: bool = True) -> Path:
        if not (root / layout.MANIFEST).is_file():
            from recon.core.data.generator import generate_dataset

            generate_dataset(root, self.data, progress=progress)
        self.check(root)
        return root


class FolderParams(Params):
    root: Path = Field(description="a dataset folder in the CONVENTIONS.md layout (manifest.json, samples/<id>/)")


class FolderSource(_ConventionsLayout):
    name = "folder"
    summary = "an existing dataset in the CONVENTIONS.md layout at params.root; never generated"
    Params = FolderParams
    fix_hint = "Point data.source.params.root at a dataset made with these settings"

    def default_root(self) -> Path:
        return Path(self.params.root)

    def prepare(self, root: Path, progress: bool = True) -> Path:
        if not (root / layout.MANIFEST).is_file():
            raise DataError(f"{root / layout.MANIFEST} is missing: the folder source reads an existing dataset in the "
                            "CONVENTIONS.md layout and never generates one (use data.source.type: synthetic for that)")
        self.check(root)
        return root


@hookimpl
def recon_stages():
    return [SyntheticSource, FolderSource]
