# Pix2Vox-A (Xie et al., ICCV 2019), every number of the paper spelled out: VGG16-bn (ImageNet,
# frozen) and a per-view 3D decoder give each view a coarse 32^3 volume, context-aware fusion
# weighs the views per voxel, and a 3D encoder-decoder refines the fused volume.
# 64^3 (not in the paper): --set data.resolution=64 (one more decoder and refiner stage).
base: enhanced_pix2vox
description: >-
  Pix2Vox-A: five 224x224 views -> VGG16-bn + per-view 3D decoder (coarse 32^3 volume each) ->
  context-aware fusion -> refiner -> 32^3 logits; plain BCE; no post-processing.
data:
  resolution: 32
  image_size: 224
model:
  encoder:
    type: pix2vox
    params: {variant: A, weights: IMAGENET1K_V1, freeze: true}
  fuser:
    type: context_aware
    params: {channels: [16, 8, 4, 2], multiscale: false, negative_slope: 0.2}
  decoder:
    type: refiner
    params: {hidden: 2048, negative_slope: 0.2}
loss:
  type: bce
postproc: []
# The paper: Adam (0.9, 0.999), lr 1e-3 (1e-4 for the fusion, which recon's single lr cannot say),
# halved after epoch 150 of 250 (recon has no step schedule: constant here), batch 64, float32.
train:
  epochs: 250
  batch_size: 64
  lr: 0.001
  weight_decay: 0
  optimizer: adam
  scheduler: none
  accumulation_steps: 1
  amp: false
  early_stopping_patience: 0
