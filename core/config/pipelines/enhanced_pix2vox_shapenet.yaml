# EnhancedPix2Vox on real data: ShapeNet in the 3D-R2N2 layout with Pix2Vox's splits (13 categories,
# 137 px RGBA renderings, 32^3 ShapeNetVox32 grids). recon never downloads it; the README says
# where to get it and where to put it (datasets/ShapeNet by default, or --data DIR).
# The views are R2N2's perspective renderings, not the five orthographic ones: view_attention
# serves any number of them. Evaluation reports IoU per category (per_kind) and the mean over
# samples, at Pix2Vox's thresholds, comparable to the published 5-view tables (README, Results).
base: enhanced_pix2vox
description: EnhancedPix2Vox on ShapeNet (3D-R2N2 renderings and voxels, Pix2Vox's splits), 32^3, any number of views.
data:
  source:
    type: r2n2_shapenet
    params:
      rendering_root: ShapeNetRendering
      voxel_root: ShapeNetVox32
      taxonomy_file: ShapeNet.json
      views: 5
      background: {train: [225, 255], eval: [240, 240]}
      crop: 128
      skip_missing: false
  views: [r2n2_00, r2n2_01, r2n2_02, r2n2_03, r2n2_04]
  resolution: 32
  image_size: 224
model:
  fuser:
    type: view_attention
    params: {hidden: 512, dropout: 0.5}
  decoder:
    type: conv3d
    params: {resolution: 32, hidden: 2048, base: 8, channels: [32, 16, 8, 4], batch_norm: true}
eval:
  # Pix2Vox's thresholds. Pix2Vox reports the best of them on the test split; recon picks one on
  # val (docs/conventions.md) and reports the test sweep beside it (`sweep.raw` is Pix2Vox's reading).
  threshold: val
  sweep: [0.2, 0.3, 0.4, 0.5]
