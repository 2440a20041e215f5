# recon's flagship on ShapeNet in the 3D-R2N2 layout: the lifting design at reference size, each
# view's map lifted through its own rendering's camera (the r2n2_shapenet source computes them from
# rendering_metadata.txt and the binvox header). Trains on any 1-8 of a model's 24 renderings.
base: recon_lift_r2n2_cpu
description: The lifting design on ShapeNet (3D-R2N2 renderings and voxels, Pix2Vox's splits), 32^3, any 1-8 views.
data:
  source:
    type: r2n2_shapenet
    params:
      rendering_root: ShapeNetRendering
      voxel_root: ShapeNetVox32
      taxonomy_file: ShapeNet.json
      views: 8
      background: {train: [225, 255], eval: [240, 240]}
      crop: 128
      skip_missing: false
  rig: {type: orthographic5}  # the renderings are the source's; nothing is generated
  view_draw: named
  image_size: 128
  num_workers: 4
  augment:
    background_swap: {p: 0.0}  # R2N2's backgrounds are the source's own (a colour per sample)
model:
  encoder:
    type: unet2d
    # 128 px views: a 5-level 2D U-Net whose maps are 32x32 (stride 4), as the CPU design's at 64 px.
    params: {channels: [16, 32, 64, 128, 256], stride: 4, out_channels: 8, image: true, context: true}
train:
  epochs: 100
  batch_size: 8
  device: auto
eval:
  threshold: val
  sweep: [0.2, 0.3, 0.4, 0.5]
