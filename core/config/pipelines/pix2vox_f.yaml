# Pix2Vox-F (Xie et al., ICCV 2019): Pix2Vox-A's training and fusion with the narrower encoder-
# decoder and no refiner; the fused probability volume is read as logits.
# 64^3 (not in the paper): --set data.resolution=64 (one more decoder stage).
base: pix2vox_a
description: >-
  Pix2Vox-F: five 224x224 views -> VGG16-bn + narrow per-view 3D decoder (coarse 32^3 volume each) ->
  context-aware fusion -> 32^3 logits; plain BCE; no post-processing.
model:
  encoder:
    type: pix2vox
    params: {variant: F, weights: IMAGENET1K_V1, freeze: true}
  decoder:
    type: logit
    params: {}
