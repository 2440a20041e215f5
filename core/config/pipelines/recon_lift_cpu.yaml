# recon_lift at 2-core CPU size: 64 px views, a 4-level 2D U-Net, lifting at 32^3 and a 3D U-Net
# whose last layer predicts each voxel's 8 children, so the 64^3 output needs no 64^3 convolutions.
# Needs the five axis-aligned orthographic views (docs/conventions.md). The evidence for each
# choice below, run by run: docs/experiments.md, section recon_lift_cpu.
base: recon_lift
description: The lifting design at CPU size; trains on 1000 samples at 64^3 on two cores.
data:
  image_size: 64
  augment:
    # Each training sample turned (views, voxels and points together) by one of the 8 turns of the
    # cube that map the five views onto themselves.
    symmetries: {p: 1.0}
    # New backgrounds for the training views, and colours jittered alike in every view of a
    # sample, so photo-consistency still holds.
    background_swap: {p: 1.0}
    color_jitter: {p: 0.8, per: sample, hue: 0.5, brightness: 0.1, contrast: 0.1, saturation: 0.1}
model:
  encoder:
    type: unet2d
    # A 4-level 2D U-Net (deepest level 8x8): reading the silhouettes off textured backgrounds.
    # image: each view's RGB, averaged to the map's 32x32, beside the 8 learned channels (for pairs).
    # context: the deepest level also reads the mean of all views' pooled features.
    params: {channels: [16, 32, 64, 128], stride: 2, out_channels: 8, image: true, context: true}
  fuser:
    type: lift
    # min: the per-voxel minimum over views is how a visual hull carves; max and mean beside it.
    # intervals: each view predicts per pixel whether its ray hits the object and where it enters
    # and leaves it, inside the span the predicted hull leaves the ray (see the lift fuser).
    # pairs (pair_channels 3): per voxel, each pair of views' squared colour difference
    # (photo-consistency); one channel per pair, so the pipeline serves its five views only, in order.
    # channels 16: the lifted statistics projected (1x1x1) before the 3D U-Net.
    # exits opposite: each view reads where its rays leave the object off the opposite view's entries.
    params: {resolution: 32, fusion: [min, max, mean, pairs], pair_channels: 3, channels: 16, intervals: true, exits: opposite}
  decoder:
    type: unet3d
    # Four levels (the deepest 4^3 sees the whole object); two 3x3x3 convolutions a level.
    params: {resolution: 64, channels: [8, 16, 32, 64], upsample: shuffle, depth: 2}
train:
  # Batch 4: twice the steps of batch 8 in the same time. bfloat16 autocast where the CPU computes
  # it natively (float32 elsewhere); 44 epochs take about 50 minutes on two threads.
  epochs: 44
  batch_size: 4
  accumulation_steps: 1
  lr: 0.001
  amp: true
  amp_cpu_bfloat16: auto
  early_stopping_patience: 6
  device: cpu
eval:
  # Each test sample also seen in the 7 other turns of the views, the 8 predictions turned back
  # and averaged (8 forward passes a sample).
  symmetries: true
