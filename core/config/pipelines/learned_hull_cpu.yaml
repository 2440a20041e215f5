# A learned visual hull: the five silhouettes lifted into 32^3 (per voxel: the minimum over views,
# which is the classical hull, the maximum and the mean), and recon_lift_cpu's 3D U-Net carving
# what the silhouettes cannot: the hull of a rotated cube is larger than the cube, and the network
# learns by how much. It reads the dataset's masks (or, with `source: image`, a background rule
# on the images), so it is the same input as the visual_hull pipeline, with learning.
base: recon_lift_cpu
description: Silhouettes -> lifted hull statistics at 32^3 -> 3D U-Net -> 64^3; trains in minutes on two cores.
model:
  encoder:
    type: silhouette
    params: {source: mask, size: 32}
  fuser:
    type: lift
    params: {resolution: 32, fusion: [min, max, mean], pair_channels: null, channels: null, sampling: nearest,
             intervals: false, exits: predicted}
  decoder:
    # One convolution a level (recon_lift_cpu has two), as it was measured.
    params: {depth: 1}
# Training is recon_lift_cpu's, for 12 epochs and without the turned samples, as it was measured
# (docs/experiments.md, learned_hull_cpu).
train:
  epochs: 12
data:
  augment:
    symmetries: {p: 0.0}
    # It reads masks, not colours: recon_lift_cpu's new backgrounds and colours would cost time for nothing.
    background_swap: {p: 0.0}
    color_jitter: {p: 0.0}
