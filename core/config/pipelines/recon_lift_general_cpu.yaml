# recon_lift_cpu's design taught to carve rather than to know the eight kinds: the eight beside the
# six procedural families that the held-out set leaves out, drawn in the four mixed looks, and the
# prediction never outside what all but one of its predicted silhouettes hold (docs/generalisation.md).
base: recon_lift_cpu
description: recon_lift_cpu on the eight kinds and six procedural families in mixed looks, carved inside its predicted silhouettes.
data:
  samples: 1200
  # The eight kinds and six procedural families: drilled_box, cup and rods stay unseen for heldout-families,
  # and stool, in procedural-train, is not yet measured at this budget (docs/generalisation.md).
  kinds: [cube, sphere, cylinder, cone, torus, pyramid, prism, ellipsoid, bracket, superquadric, vase, extrusion,
          plate, assembly]
  # shaded, flat, textured, studio: one per sample; foreign stays unseen for second-appearance.
  appearance: mix
model:
  fuser:
    # Each voxel's logit at most its views' second-lowest hit logit: outside what four of the five
    # predicted silhouettes hold nothing is predicted, so the network learns only what to carve from
    # that; one view's miss of a thin part is the network's to judge, not carved away for good.
    params: {inside_hull: true, hull_misses: 1}
