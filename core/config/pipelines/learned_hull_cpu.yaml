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
    # The 3D U-Net it was measured with: one convolution a level (recon_lift_cpu now has two).
    params: {depth: 1}
# Training is recon_lift_cpu's batch 4, for the 12 epochs and without the turned samples it was
# measured with: test IoU 0.798 on
# the 1000-sample posed split averaged over the views' 8 turns (recon_lift_cpu's eval.symmetries),
# 0.792 from the model alone, 0.786 at batch 8.
train:
  epochs: 12
data:
  augment:
    symmetries: {p: 0.0}
    # It reads masks, not colours: recon_lift_cpu's new backgrounds and colours would cost time for nothing.
    background_swap: {p: 0.0}
    color_jitter: {p: 0.0}
