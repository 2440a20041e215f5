# The main CPU pipeline with this package's median fuser in place of the attention over views.
base: enhanced_pix2vox_cpu
name: example_median_cpu
description: enhanced_pix2vox_cpu with the views fused by their median (recon-plugin-example)
model:
  fuser:
    type: median
    params: {trim: 0}
