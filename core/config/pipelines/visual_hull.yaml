# The non-learned baseline: intersect the extrusions of the five silhouettes. The masks are
# resampled to the grid and lifted there; the minimum over views carves the hull.
# No stage has parameters, so training is skipped; the loss only reports.
base: enhanced_pix2vox
description: Visual hull of the views' masks at the data resolution (no learning).
model:
  encoder:
    type: silhouette
    params: {source: mask}
  fuser:
    type: lift
    params: {fusion: [min], sampling: nearest}
  decoder:
    type: affine
    params: {level: 0.5}
loss:
  type: bce
postproc: []
eval:
  threshold: 0.5
