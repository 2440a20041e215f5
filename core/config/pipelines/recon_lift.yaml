# The camera-aware lifting flagship at reference size: each view's U-Net map is sampled
# into a 32^3 grid along its camera axis, fused per voxel (mean, max, learned attention), and a
# 3D U-Net decodes it to 64^3. Data, loss and training follow the seed paper.
base: enhanced_pix2vox
description: >-
  Five 224x224 views -> 2D U-Net maps (56x56x32) -> lift into 32^3 along each camera axis,
  per-voxel mean/max/attention over views -> 1x1x1 to 64 channels -> 3D U-Net -> 64^3 logits.
model:
  encoder:
    type: unet2d
    params: {channels: [32, 64, 128, 256], stride: 4, out_channels: 32, batch_norm: true}
  fuser:
    type: lift
    params: {resolution: 32, fusion: [mean, max, attention], channels: 64, sampling: bilinear}
  decoder:
    type: unet3d
    params: {resolution: 64, channels: [64, 128, 256], upsample: trilinear, head_channels: 16, batch_norm: true}
# The lifted volume is already sharp: no blur or dilation, only the threshold picked on val.
postproc:
  - {type: threshold, params: {value: eval}}
