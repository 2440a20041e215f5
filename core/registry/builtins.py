"""The built-in plugins, registered from this explicit list so nothing depends on import order.

Each module is written as a third-party plugin would be: it uses only ``recon.core``'s public API
and implements the hooks of :mod:`recon.core.registry.hookspecs`.
"""

BUILTIN_PLUGINS: tuple[str, ...] = (
    "recon.core.config.builtin_pipelines",
    "recon.plugins.datasets.conventions",
    "recon.plugins.datasets.r2n2_shapenet",
    "recon.plugins.encoders.resnet",
    "recon.plugins.encoders.timm_backbone",
    "recon.plugins.encoders.unet2d",
    "recon.plugins.encoders.silhouette",
    "recon.plugins.encoders.pix2vox",
    "recon.plugins.fusers.attention",
    "recon.plugins.fusers.pooling",
    "recon.plugins.fusers.lift",
    "recon.plugins.fusers.context_aware",
    "recon.plugins.decoders.conv3d",
    "recon.plugins.decoders.unet3d",
    "recon.plugins.decoders.affine",
    "recon.plugins.decoders.refiner",
    "recon.plugins.losses.bce",
    "recon.plugins.losses.dice",
    "recon.plugins.losses.focal",
    "recon.plugins.losses.iou",
    "recon.plugins.losses.composite",
    "recon.plugins.postproc.gaussian",
    "recon.plugins.postproc.threshold",
    "recon.plugins.postproc.morphology",
)
