# EnhancedPix2Vox made small enough to train on a 2-core CPU in minutes (the README's main job):
# ResNet18 from random initialisation, 64 px views, 32^3 grids, a few hundred samples.
base: enhanced_pix2vox
description: The seed paper's design at CPU size, for the README's first run.
data:
  samples: 320
  resolution: 32
  image_size: 64
model:
  encoder:
    type: resnet
    params: {arch: resnet18, weights: none, output: pooled}
  fuser:
    type: attention
    params: {hidden: 128, dropout: 0.5}
  decoder:
    type: conv3d
    params: {resolution: 32, hidden: 512, base: 8, channels: [32, 16, 8, 4]}
train:
  epochs: 8
  batch_size: 16
  accumulation_steps: 1
  lr: 0.001
  early_stopping_patience: 4
  device: cpu
