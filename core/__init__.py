"""recon's public API: what plugins and users import.

>>> from recon.core import load_pipeline, build_model
>>> spec = load_pipeline("enhanced_pix2vox", ["model.encoder.params.weights=none"])
>>> model = build_model(spec)
"""

from recon.core.errors import CheckpointError, DataError, PipelineError, PluginError, ReconError, ShapeError
from recon.core.model.contracts import FeatureSpec
from recon.core.model.layers import Conv3d, UpsamplingSequential
from recon.core.model.stages import BuildContext, Decoder, Encoder, FusionOutput, Fuser, Loss, Params, PostProcessor, Stage
from recon.core.registry import ENTRY_POINT_GROUP, get_registry, hookimpl, reset_registry
from recon.core.config.loader import dump_pipeline, load_pipeline, load_pipeline_dict
from recon.core.config.schema import PipelineSpec
from recon.core.model.builder import PostprocChain, build_loss, build_model, build_postproc, build_stage
from recon.core.model.reconstructor import Reconstructor, ReconOutput

__version__ = "0.1.0"

__all__ = [
    "BuildContext", "CheckpointError", "Conv3d", "DataError", "Decoder", "ENTRY_POINT_GROUP", "Encoder", "FeatureSpec",
    "FusionOutput", "Fuser", "Loss", "Params", "PipelineError", "PipelineSpec", "PluginError", "PostProcessor",
    "PostprocChain", "ReconError", "ReconOutput", "Reconstructor", "ShapeError", "Stage", "build_loss",
    "build_model", "build_postproc", "build_stage", "dump_pipeline", "get_registry", "hookimpl", "load_pipeline",
    "UpsamplingSequential", "load_pipeline_dict", "reset_registry",
]
