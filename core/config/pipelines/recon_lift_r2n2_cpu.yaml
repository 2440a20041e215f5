# recon_lift_cpu on perspective views at any pose: the r2n2 rig's renderings (24 a sample, drawn
# as 3D-R2N2 drew ShapeNet's), 32^3 grids as ShapeNetVox32. Each view's map is lifted through its
# own camera, so one model serves 1 to 8 views in any order. The evidence: docs/experiments.md,
# section recon_lift_r2n2_cpu.
base: recon_lift_cpu
description: The lifting design on R2N2-like perspective views (the r2n2 rig), 32^3, any 1-8 views, on two cores.
data:
  rig: {type: r2n2}
  resolution: 32
  image_size: 64
  views: [r2n2_00, r2n2_01, r2n2_02, r2n2_03, r2n2_04, r2n2_05, r2n2_06, r2n2_07]
  # Training fills the 8 slots with 8 of a sample's 24 views at random, and each batch takes the
  # first k of them, k from 1 to 8, as Pix2Vox trains on R2N2; evaluation takes the first k.
  view_draw: random
  train_views: [1, 8]
  # Validation reads each val sample with 1 to 8 views in equal shares, so the epoch kept and its
  # threshold are the best over the counts served, not the best for 8.
  val_views: [1, 8]
  augment:
    symmetries: {p: 0.0}  # the turns of the cube map the five views onto themselves, not these
model:
  fuser:
    type: lift
    # variance: photo-consistency in one channel whatever the number of views (pairs need the
    # same views in the same order); no opposite views among perspective cameras.
    # Lifted at the grid's own 32^3 (a training step 2x slower than 16^3 with 8 children a voxel,
    # for +0.01 to +0.02 IoU at 2 to 8 views), and never outside the hull of the predicted
    # silhouettes (inside_hull: +0.01 to +0.02 at 3 to 8 views).
    params: {resolution: 32, fusion: [min, max, mean, variance], pair_channels: 3, channels: 16, intervals: true,
             exits: predicted, inside_hull: true}
  decoder:
    type: unet3d
    # Group norm, not batch norm: each batch has its own number of views, whose fused statistics
    # differ, and batch norm's running ones then fit no one count (+0.02 val IoU over 1-8 views).
    params: {resolution: 32, channels: [8, 16, 32, 64], upsample: shuffle, depth: 2, group_norm: 4}
train:
  # 20 epochs: +0.005 to +0.011 IoU over 12 at every number of views; 59 minutes on two cores
  # in float32 (about 40 in bfloat16, scaled from 12 epochs' 24).
  epochs: 20
eval:
  symmetries: false
