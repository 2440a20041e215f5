# recon_lift_cpu's design taught to carve rather than to know the eight kinds: the eight beside the
# seven procedural families that the held-out set leaves out, drawn in the four mixed looks, and the
# prediction never outside what all but one of its predicted silhouettes hold (docs/generalisation.md).
base: recon_lift_cpu
description: recon_lift_cpu on the eight kinds and seven procedural families in mixed looks, carved inside its predicted silhouettes.
data:
  samples: 1200
  # The eight kinds and procedural-train: drilled_box, cup and rods stay unseen for heldout-families; the
  # stool's round legs are what teaches the network to keep thin round parts (docs/generalisation.md).
  kinds: [cube, sphere, cylinder, cone, torus, pyramid, prism, ellipsoid, procedural-train]
  # shaded, flat, textured, studio: one per sample; foreign stays unseen for second-appearance.
  appearance: mix
model:
  fuser:
    # Each voxel's logit at most its views' second-lowest hit logit: outside what four of the five
    # predicted silhouettes hold nothing is predicted, so the network learns only what to carve from
    # that; one view's miss of a thin part is the network's to judge, not carved away for good.
    params: {inside_hull: true, hull_misses: 1}
