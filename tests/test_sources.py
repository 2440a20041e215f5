"""Dataset sources as plugins: the synthetic default, the folder source, validation of data.source
through the registry, and a third-party source found through an entry point."""

from __future__ import annotations

import pytest

from recon.core import (
    DataError,
    PipelineError,
    get_registry,
    load_pipeline,
    reset_registry,
)
from recon.core.config.data import DataSpec
from recon.core.data.sources import DatasetSource, data_hash
from recon.core.run.datasets import dataset_root, ensure_dataset, open_split

from support import TINY, make_distribution


@pytest.fixture(autouse=True)
def _fresh_registry():
    reset_registry()
    yield
    reset_registry()


def test_builtin_sources_are_registered_as_a_stage():
    registry = get_registry()
    assert {"synthetic", "folder", "r2n2_shapenet"} <= set(registry["dataset"].names())
    assert all(issubclass(e.cls, DatasetSource) and e.summary for e in registry["dataset"].entries())


def test_synthetic_is_the_default_and_keeps_the_old_folder_names(tmp_path):
    spec = load_pipeline("enhanced_pix2vox_cpu")
    assert spec.data.source.type == "synthetic" and spec.data.source.params == {}
    assert ("data.source", "dataset", spec.data.source) in spec.stage_specs()
    # The source is not content: a dataset generated before sources were plugins keeps its hash.
    assert data_hash(spec.data) == data_hash(spec.data.model_copy(update={"source": DataSpec().source}))
    assert str(dataset_root(spec)).startswith("datasets/") and dataset_root(spec, tmp_path) == tmp_path


def test_unknown_source_and_bad_params_name_the_key():
    with pytest.raises(
        PipelineError, match=r"unknown dataset 'foldr' at .*data\.source\.type\n  did you mean 'folder'\?"
    ):
        load_pipeline("enhanced_pix2vox_cpu", ["data.source.type=foldr"])
    with pytest.raises(PipelineError) as e:
        load_pipeline("enhanced_pix2vox_cpu", ["data.source.type=folder"])
    assert "invalid parameters for dataset 'folder' at" in str(e.value) and "data.source.params" in str(e.value)
    assert "- root: missing" in str(e.value)
    with pytest.raises(PipelineError, match=r"- vews: unknown parameter \(did you mean 'views'\?\)"):
        load_pipeline("enhanced_pix2vox_shapenet", ["data.source.params.vews=3"])


def test_folder_source_reads_an_existing_dataset_and_never_generates(tiny_data, tmp_path):
    spec = load_pipeline(
        "enhanced_pix2vox_cpu", TINY + ["data.source.type=folder", f"data.source.params.root={tiny_data}"]
    )
    root = dataset_root(spec)
    assert root == tiny_data and ensure_dataset(spec, root) == tiny_data
    reference = load_pipeline("enhanced_pix2vox_cpu", TINY)
    a, b = open_split(spec, root, "test")[0], open_split(reference, tiny_data, "test")[0]
    assert a["id"] == b["id"] and (a["images"] == b["images"]).all() and (a["voxels"] == b["voxels"]).all()

    empty = load_pipeline(
        "enhanced_pix2vox_cpu", TINY + ["data.source.type=folder", f"data.source.params.root={tmp_path}"]
    )
    with pytest.raises(DataError, match=r"manifest\.json is missing: the folder source .* never generates"):
        ensure_dataset(empty, tmp_path)
    assert not (tmp_path / "samples").exists()
    misfit = load_pipeline(
        "enhanced_pix2vox_cpu",
        TINY
        + [
            "data.resolution=32",
            "model.decoder.params.resolution=32",
            "data.source.type=folder",
            f"data.source.params.root={tiny_data}",
        ],
    )
    with pytest.raises(DataError, match=r"does not match .* its grids are 16\^3, the pipeline's data.resolution is 32"):
        ensure_dataset(misfit, tiny_data)


def test_the_five_views_rig_refuses_views_of_its_own(tmp_path):
    spec = load_pipeline("enhanced_pix2vox_cpu", ["data.views=[front, r2n2_01]", "model.fuser.type=view_attention"])
    with pytest.raises(PipelineError, match=r"data.views names r2n2_01, but the synthetic source's rig orthographic5 "
                                            r"renders only the conventions' views .* set data.rig"):
        ensure_dataset(spec, tmp_path)
    assert not any(tmp_path.iterdir())  # refused before generating anything


THIRD_PARTY_SOURCE = """
    from pathlib import Path

    import torch
    from recon.core import Params, hookimpl
    from recon.core.data.sources import DatasetSource

    class BlankParams(Params):
        count: int = 3

    class BlankSource(DatasetSource):
        name = "blank"
        summary = "empty grids and grey views"
        Params = BlankParams

        def default_root(self):
            return Path("unused")

        def prepare(self, root, progress=True):
            return root

        def open(self, root, split, augment=False, load_points=False):
            d, v = self.data, tuple(self.data.views)
            item = {"id": "0", "images": torch.zeros(len(v), 3, d.image_size, d.image_size),
                    "masks": torch.zeros(len(v), d.image_size, d.image_size, dtype=torch.bool),
                    "voxels": torch.zeros((d.resolution,) * 3), "points": torch.zeros(0, 3),
                    "kind": "blank", "views": v, "meta": {}}
            return [dict(item, id=str(i)) for i in range(self.params.count)]

    @hookimpl
    def recon_stages():
        return [BlankSource]
"""


def test_third_party_source_plugs_in(tmp_path, monkeypatch):
    make_distribution(tmp_path, "recon-blank", "0.1", "recon_blank", THIRD_PARTY_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    reset_registry()
    assert str(get_registry()["dataset"].get("blank").source) == "recon-blank 0.1"
    spec = load_pipeline("enhanced_pix2vox_cpu", ["data.source={type: blank, params: {count: 2}}"])
    assert spec.data.source.params == {"count": 2}
    assert dataset_root(spec).name == "unused"
    assert len(open_split(spec, tmp_path, "train")) == 2
