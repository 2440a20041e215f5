"""recon's public API: everything a plugin or a user imports, from this one module.

>>> from recon.core import load_pipeline, build_model
>>> spec = load_pipeline("enhanced_pix2vox", ["model.encoder.params.weights=none"])
>>> model = build_model(spec)

The names in ``__all__`` are the stable surface (docs/plugins.md lists them by purpose). The
subpackages (``recon.core.contracts``, ``.registry``, ``.config``, ``.data``, ``.model``, ...) are
internal: their module names may change between releases. Every built-in plugin imports from
here only, as a third-party one would; a test holds them to it.

Names that pull in a wing a plugin rarely needs (dataset generation, checkpoints, user-image
reconstruction) load on first use, so importing a plugin stays cheap.
"""

from importlib import import_module

from .config.data import DataSpec
from .config.loader import dump_pipeline, load_pipeline, load_pipeline_dict
from .config.schema import PipelineSpec
from .contracts.cameras import (
    CAMERA_DIM,
    R2N2_DISTANCE,
    R2N2_FOCAL,
    Camera,
    cameras_tensor,
    look_at,
    pinhole,
    r2n2_camera,
    r2n2_metadata_camera,
    view_camera,
)
from .contracts.errors import CheckpointError, DataError, PipelineError, PluginError, ReconError, ShapeError
from .contracts.features import FeatureSpec
from .contracts.files import read_json
from .contracts.geometry import (
    VIEW_NAMES,
    ViewError,
    as_seen_from,
    check_views,
    grid_to_camera,
    hull_intervals,
    interval_volume,
    lift,
    no_camera_message,
    opposite_view,
    ray_intervals,
    resample_maps,
    resize_mask,
    visual_hull,
    without_camera,
)
from .contracts.images import IMAGENET_MEAN, IMAGENET_STD, denormalize, normalize
from .contracts.lifting import (
    hull_rays,
    interval_through,
    lift_through,
    march,
    pixel_rays,
    rays_of_grid,
    table_cameras,
    table_view,
    visual_hull_through,
    voxel_projections,
)
from .contracts.nodes import StageSpec
from .contracts.stages import (
    BuildContext,
    DatasetSource,
    Decoder,
    Encoder,
    Fuser,
    FusionOutput,
    Loss,
    Params,
    PostProcessor,
    Stage,
)
from .model.builder import PostprocChain, build_loss, build_model, build_postproc
from .model.functional import soft_overlap, unfold_children, upsampled
from .model.layers import Conv3d, UpsamplingSequential
from .model.reconstructor import ReconOutput, Reconstructor
from .outputs.binvox import Binvox, read_binvox, write_binvox
from .registry import ENTRY_POINT_GROUP, build_stage, get_registry, hookimpl, reset_registry

__version__ = "0.1.0"

# name -> module, imported on first use (PEP 562)
_LAZY = {
    "load_into": "recon.core.model.weights",
    "load_state_dict_file": "recon.core.model.weights",
    "torchvision_weights": "recon.core.model.weights",
    "Augmenter": "recon.core.data.augment",
    "MultiViewDataset": "recon.core.data.dataset",
    "collate_views": "recon.core.data.dataset",
    "generate_dataset": "recon.core.data.generator",
    "generate_mesh_dataset": "recon.core.data.mesh_dataset",
    "MANIFEST": "recon.core.data.layout",
    "read_manifest": "recon.core.data.layout",
    "DATASETS_DIR": "recon.core.data.sources",
    "data_hash": "recon.core.data.sources",
    "load_model": "recon.core.run.checkpoint",
    "ReconstructionPipeline": "recon.core.reconstruct.pipeline",
}

__all__ = [
    # stage contracts
    "BuildContext", "DatasetSource", "Decoder", "Encoder", "FeatureSpec", "FusionOutput", "Fuser", "Loss", "Params",
    "PostProcessor", "Stage", "StageSpec",
    # errors a user reads
    "CheckpointError", "DataError", "PipelineError", "PluginError", "ReconError", "ShapeError", "ViewError",
    # the registry
    "ENTRY_POINT_GROUP", "build_stage", "get_registry", "hookimpl", "reset_registry",
    # pipelines
    "DataSpec", "PipelineSpec", "dump_pipeline", "load_pipeline", "load_pipeline_dict",
    # models
    "PostprocChain", "ReconOutput", "Reconstructor", "build_loss", "build_model", "build_postproc", "load_model",
    # layers and weights for plugins
    "Conv3d", "UpsamplingSequential", "soft_overlap", "unfold_children", "upsampled", "load_into",
    "load_state_dict_file", "torchvision_weights",
    # views, cameras and grids
    "CAMERA_DIM", "Camera", "R2N2_DISTANCE", "R2N2_FOCAL", "cameras_tensor", "look_at", "pinhole", "r2n2_camera",
    "r2n2_metadata_camera", "view_camera", "hull_rays", "interval_through", "lift_through", "march", "pixel_rays",
    "rays_of_grid", "table_cameras", "table_view", "visual_hull_through", "voxel_projections",
    "VIEW_NAMES", "as_seen_from", "check_views", "grid_to_camera", "hull_intervals", "interval_volume", "lift",
    "no_camera_message", "opposite_view", "ray_intervals", "resample_maps", "resize_mask", "visual_hull",
    "without_camera",
    # images and datasets
    "IMAGENET_MEAN", "IMAGENET_STD", "denormalize", "normalize", "Augmenter", "MultiViewDataset", "collate_views",
    "generate_dataset", "generate_mesh_dataset", "MANIFEST", "read_manifest", "DATASETS_DIR", "data_hash",
    # files
    "Binvox", "read_binvox", "write_binvox", "read_json",
    # a user's images
    "ReconstructionPipeline",
]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
