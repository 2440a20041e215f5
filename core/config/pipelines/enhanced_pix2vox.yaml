# EnhancedPix2Vox, every number of the paper spelled out.
description: >-
  The seed paper: five 224x224 views -> ResNet50 (2048-d per view) -> attention MLP over views ->
  Linear/Conv3d decoder -> 64^3 logits; composite loss; Gaussian, threshold and morphology.
data:
  samples: 1000
  seed: 0
  resolution: 64
  image_size: 224
  views: [front, left, right, back, top]
  points: 2048
  split: {train: 0.8, val: 0.1, test: 0.1}
model:
  encoder:
    type: resnet
    params: {arch: resnet50, weights: IMAGENET1K_V1, output: pooled}
  fuser:
    type: attention
    params: {hidden: 512, dropout: 0.5}
  decoder:
    type: conv3d
    params: {resolution: 64, hidden: 2048, base: 8, channels: [32, 16, 8, 4], batch_norm: true}
loss:
  type: composite
  params:
    terms:
      - {type: bce, weight: 0.3}
      - {type: dice, weight: 0.3}
      - {type: focal, weight: 0.2, params: {alpha: 0.25, gamma: 2.0}}
      - {type: iou, weight: 0.2}
postproc:
  - {type: gaussian, params: {sigma: 1.0}}
  - {type: threshold, params: {value: eval}}
  - {type: closing, params: {iterations: 1}}
  - {type: dilation, params: {iterations: 1}}
train:
  epochs: 100
  batch_size: 8
  lr: 0.0005
  weight_decay: 0.0001
  optimizer: adam
  scheduler: cosine
  accumulation_steps: 2
  amp: true
  early_stopping_patience: 15
  device: auto
eval:
  threshold: val
  sweep: [0.2, 0.3, 0.4, 0.5, 0.6]
