# EnhancedPix2Vox made small enough to train on a 2-core CPU in minutes (the README's main job):
# ResNet18 from random initialisation, 32 px views (a pixel per voxel column), 32^3 grids, 400 samples.
# The evidence for its choices: docs/experiments.md (enhanced_pix2vox_cpu) and docs/speed.md.
base: enhanced_pix2vox
description: The seed paper's design at CPU size, for the README's first run.
data:
  samples: 400
  resolution: 32
  image_size: 32
  # No loader processes: they would only take the two cores from the model.
  num_workers: 0
model:
  encoder:
    type: resnet
    params: {arch: resnet18, weights: none, output: pooled}
  fuser:
    type: attention
    params: {hidden: 128, dropout: 0.5}
  decoder:
    type: conv3d
    # base 4: the linear layers give a 4^3 x 32 volume (not the paper's 8^3) and the convolutions
    # one more doubling: a much smaller last linear layer for the same IoU.
    params: {resolution: 32, hidden: 512, base: 4, channels: [32, 16, 8, 4]}
train:
  epochs: 16
  batch_size: 16
  accumulation_steps: 1
  lr: 0.001
  early_stopping_patience: 5
  device: cpu
