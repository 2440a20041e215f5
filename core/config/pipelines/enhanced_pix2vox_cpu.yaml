# EnhancedPix2Vox made small enough to train on a 2-core CPU in minutes (the README's main job):
# ResNet18 from random initialisation, 32 px views, 32^3 grids, 400 samples.
# Measured on 2 idle cores: about 5.5 s an epoch (1 min 48 s for the main job,
# the dataset's generation included); 64 px views cost about 5x more in the ResNet for little gain
# at 32^3, where a view's pixel already matches a voxel column.
base: enhanced_pix2vox
description: The seed paper's design at CPU size, for the README's first run.
data:
  samples: 400
  resolution: 32
  image_size: 32
  # Loader processes only steal the two cores from the model: reading a sample takes ~2 ms.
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
    # base 4: the linear layers give a 4^3 x 32 volume and the convolutions one more doubling.
    # At 8^3 the last linear layer's 33.5 MB of weights cost a third of the encoder at one sample
    # (4.5 against 15 ms); at 4^3 it is 4 MB, 8.4M parameters fewer, and the main job's test IoU
    # did not fall: 0.472 against 0.463 on one thread (same seed and data), 0.458 on two.
    # upsample: shuffle (the last doubling as each voxel's 8 children, nothing at 32^3) halves the
    # decoder again but cost IoU: 0.428, and 0.460 with channels [32, 16, 16, 8].
    params: {resolution: 32, hidden: 512, base: 4, channels: [32, 16, 8, 4]}
train:
  epochs: 16
  batch_size: 16
  accumulation_steps: 1
  lr: 0.001
  early_stopping_patience: 5
  device: cpu
