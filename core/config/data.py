"""The pipeline file's ``data`` section: where the samples come from and how they look."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Optional

from pydantic import AfterValidator, Field, StrictInt, field_validator, model_validator

from ..contracts.cameras import R2N2_FOCAL
from ..contracts.geometry import VIEW_NAMES, ViewError, check_views
from ..contracts.nodes import StageSpec, Strict

SHAPE_KINDS: tuple[str, ...] = ("cube", "sphere", "cylinder", "cone", "torus", "pyramid", "prism", "ellipsoid")
# The procedural families beyond the eight (recon.core.data.procedural, docs/shapes.md); ``kinds: procedural``
# (or the word among other names) stands for all of them. The eight stay the default.
PROCEDURAL_KINDS: tuple[str, ...] = ("drilled_box", "cup", "bracket", "superquadric", "vase", "extrusion", "plate",
                                     "rods", "stool", "assembly")
KNOWN_KINDS: tuple[str, ...] = SHAPE_KINDS + PROCEDURAL_KINDS
# The families the held-out set ``heldout-families`` draws (docs/generalisation.md): never to be trained on, so
# ``procedural-train`` mixes the others. Each has a relative among those trained on (a drilled box's holes, a plate's;
# a cup's cavity, a hollow vase's; rods' round thin parts, a stool's legs and rungs), so the set asks whether what
# was learnt of a property carries over to a shape never seen.
HELDOUT_FAMILIES: tuple[str, ...] = ("drilled_box", "cup", "rods")
KIND_MIXES: dict[str, tuple[str, ...]] = {
    "procedural": PROCEDURAL_KINDS,
    "procedural-train": tuple(k for k in PROCEDURAL_KINDS if k not in HELDOUT_FAMILIES),
}
BACKGROUND_KINDS: tuple[str, ...] = ("flat", "gradient", "noise", "stripes", "checks", "texture")
# Backgrounds the generator's own look never draws (the ``foreign`` appearance's).
OTHER_BACKGROUND_KINDS: tuple[str, ...] = ("horizon", "blobs", "radial")
# How the generator draws a sample's views (docs/shapes.md, appearances): ``shaded`` is its own look, byte for byte
# what it drew before appearances existed; ``mix`` draws one of MIXED_APPEARANCES per sample. ``foreign`` is the
# look of the held-out set ``second-appearance``, and ``mix`` leaves it out, so no mix has seen it.
APPEARANCES: tuple[str, ...] = ("shaded", "flat", "textured", "studio", "foreign")
MIXED_APPEARANCES: tuple[str, ...] = ("shaded", "flat", "textured", "studio")
DEFAULT_APPEARANCE = "shaded"


def _ordered(pair: tuple[float, float]) -> tuple[float, float]:
    if pair[0] > pair[1]:
        raise ValueError(f"a range (low, high) is needed, and {pair[0]} is above {pair[1]}")
    return pair


# (low, high) ranges of augmentation draws: factors above 0, and areas that are fractions of the image.
FactorRange = Annotated[tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)]], AfterValidator(_ordered)]
AreaRange = Annotated[
    tuple[Annotated[float, Field(gt=0, le=1)], Annotated[float, Field(gt=0, le=1)]], AfterValidator(_ordered)
]


class SplitSpec(Strict):
    train: float = Field(0.8, ge=0, le=1)
    val: float = Field(0.1, ge=0, le=1)
    test: float = Field(0.1, ge=0, le=1)

    @model_validator(mode="after")
    def _some_samples(self) -> "SplitSpec":
        if self.train + self.val + self.test <= 0:
            raise ValueError("the split fractions sum to 0; at least one of train, val and test must be above 0")
        return self


class RotationAug(Strict):
    p: float = Field(0.0, ge=0, le=1, description="probability per view")
    degrees: float = Field(10.0, ge=0, le=180, description="uniform in [-degrees, degrees]")


class AffineAug(Strict):
    p: float = Field(0.0, ge=0, le=1)
    translate: float = Field(0.05, ge=0, le=0.5, description="fraction of the image size")
    scale: FactorRange = (0.9, 1.1)
    shear: float = Field(5.0, ge=0, le=45, description="degrees")


class ColorJitterAug(Strict):
    p: float = Field(0.0, ge=0, le=1)
    brightness: float = Field(0.2, ge=0)
    contrast: float = Field(0.2, ge=0)
    saturation: float = Field(0.2, ge=0)
    hue: float = Field(0.02, ge=0, le=0.5)
    per: Literal["view", "sample"] = Field(
        "view", description="view: each view jittered on its own; sample: one draw of the four factors for all "
        "the views of a sample, so a surface keeps one colour in every view that sees it (what "
        "photo-consistency reads)")


class ResizedCropAug(Strict):
    p: float = Field(0.0, ge=0, le=1)
    scale: AreaRange = (0.8, 1.0)
    ratio: FactorRange = (3 / 4, 4 / 3)


class ErasingAug(Strict):
    p: float = Field(0.0, ge=0, le=1)
    scale: AreaRange = (0.02, 0.1)
    ratio: FactorRange = (0.3, 3.3)


class SymmetryAug(Strict):
    p: float = Field(0.0, ge=0, le=1, description="probability per sample of turning the whole sample (views, "
                     "voxels, points) by one of the symmetries of its view set that keep up up (the identity among "
                     "them), drawn uniformly: 8 for the five views")


class BackgroundSwapAug(Strict):
    p: float = Field(0.0, ge=0, le=1)
    kinds: list[str] = Field(default_factory=lambda: list(BACKGROUND_KINDS))

    @field_validator("kinds")
    @classmethod
    def _kinds(cls, v: list[str]) -> list[str]:
        bad = [k for k in v if k not in BACKGROUND_KINDS]
        if bad or not v:
            raise ValueError(f"unknown background kind {bad[0]!r}; known: {', '.join(BACKGROUND_KINDS)}"
                             if bad else "at least one background kind is needed")
        return v


class AugmentSpec(Strict):
    """Training-time augmentation. ``symmetries`` turns a whole sample (its views, voxels and
    points together, exactly: see :func:`recon.core.contracts.geometry.view_symmetries`); the others apply
    to each view independently (with its mask), but ``color_jitter.per: sample`` jitters all the
    views of a sample alike.

    Every probability defaults to 0: nothing changes unless the pipeline asks. Geometric
    transforms of single views (rotation, affine, crop) move the silhouette off the camera
    geometry that camera-aware stages assume; use them mildly.
    """

    symmetries: SymmetryAug = Field(default_factory=SymmetryAug)

    rotation: RotationAug = Field(default_factory=RotationAug)
    affine: AffineAug = Field(default_factory=AffineAug)
    color_jitter: ColorJitterAug = Field(default_factory=ColorJitterAug)
    resized_crop: ResizedCropAug = Field(default_factory=ResizedCropAug)
    erasing: ErasingAug = Field(default_factory=ErasingAug)
    background_swap: BackgroundSwapAug = Field(default_factory=BackgroundSwapAug)

    @property
    def enabled(self) -> bool:
        return any(getattr(self, name).p > 0 for name in type(self).model_fields)


RIG_PREFIX = {"r2n2": "r2n2", "sphere": "sphere"}  # a rig's views are named <prefix>_<index>


class RigSpec(Strict):
    """The cameras the synthetic generator renders each sample through."""

    type: Literal["orthographic5", "r2n2", "sphere"] = Field(
        "orthographic5", description="orthographic5: the conventions' five views (data.views of them); r2n2: "
        "perspective views drawn as 3D-R2N2 drew them (azimuth uniform in [0, 360), elevation in [25, 30], "
        "distance ratio in [0.65, 0.95], Blender's lens); sphere: N views spread evenly over a sphere")
    views: Optional[StrictInt] = Field(None, ge=1, le=64, description="views per sample: r2n2 24 by default; sphere: N "
                                 "(required)")
    distance: float = Field(2.0, gt=0.5, le=100, description="sphere: the cameras' distance from the cube's centre")
    focal: float = Field(R2N2_FOCAL, gt=0, le=100, description="r2n2, sphere: focal length as a fraction of the "
                         "image's width (35/32: Blender's default lens)")

    @model_validator(mode="after")
    def _count(self) -> "RigSpec":
        if self.type == "orthographic5" and self.views is not None:
            raise ValueError("views sets how many views a perspective rig renders; orthographic5 renders data.views")
        if self.type == "sphere" and self.views is None:
            raise ValueError("a sphere rig needs its number of views (rig.views)")
        return self

    @property
    def count(self) -> int:
        return self.views or 24

    def view_names(self) -> Optional[tuple[str, ...]]:
        """The names of the views this rig renders, or None for orthographic5 (data.views)."""
        if self.type == "orthographic5":
            return None
        return tuple(f"{RIG_PREFIX[self.type]}_{i:02d}" for i in range(self.count))


class DataSpec(Strict):
    """Where the samples come from and how they look. Defaults follow the seed paper."""

    source: StageSpec = Field(
        default_factory=lambda: StageSpec(type="synthetic"),
        description="where the samples come from: a dataset plugin (synthetic, folder, r2n2_shapenet, ...)",
    )
    root: Optional[Path] = Field(
        None, description="dataset folder; the synthetic source generates it there when absent"
    )
    samples: StrictInt = Field(1000, ge=1)
    seed: StrictInt = Field(0, ge=0)
    resolution: Literal[16, 32, 64, 128] = 64
    image_size: StrictInt = Field(224, ge=16, le=1024)
    views: list[str] = Field(default_factory=lambda: list(VIEW_NAMES), description="the views the model takes, in "
                             "order: of the conventions' five, or slots of a dataset's own views (r2n2_00, ...)")
    rig: RigSpec = Field(default_factory=RigSpec)
    view_draw: Literal["named", "random"] = Field(
        "named", description="named: each view is read by its name; random: the dataset holds more views than the "
        "model takes (a rig's, R2N2's 24): training draws them at random for the slots, evaluation takes the first")
    train_views: Optional[tuple[StrictInt, StrictInt]] = Field(
        None, description="each training batch takes the first k of its views (drawn at random: view_draw random, "
        "or a source that draws them, as r2n2_shapenet), k uniform in [low, high], so the model serves any k from "
        "low to len(views); none: always len(views)")
    val_views: Optional[tuple[StrictInt, StrictInt]] = Field(
        None, description="validation (the kept epoch, the threshold) reads each val sample with its first k views, "
        "the k's of [low, high] dealt evenly over the split, so the kept model is the best over the view counts it "
        "serves; none: every sample with all len(views)")
    kinds: list[str] = Field(default_factory=lambda: list(SHAPE_KINDS), description="the shape kinds, dealt to the "
                             "samples in turn (sample i is of kind i mod len(kinds)): names of the eight and of the "
                             "procedural families; 'procedural' stands for all the families, 'procedural-train' for "
                             "all but the held-out ones (docs/generalisation.md)")
    appearance: Literal[APPEARANCES + ("mix",)] = Field(  # type: ignore[valid-type]
        DEFAULT_APPEARANCE, description="how the synthetic views are drawn (docs/shapes.md): shaded, the "
        "generator's own look; flat colours; textured; studio (several lights, highlights); foreign (the held-out "
        "look: flat colours, several lights, other backgrounds); mix: one of shaded, flat, textured, studio per sample")
    pose: Literal["none", "yaw", "any"] = "any"
    points: StrictInt = Field(2048, ge=1)
    voxelizer: Literal["exact", "paper"] = "exact"
    split: SplitSpec = Field(default_factory=SplitSpec)
    num_workers: StrictInt = Field(2, ge=0)
    augment: AugmentSpec = Field(default_factory=AugmentSpec)

    @field_validator("views")
    @classmethod
    def _views(cls, v: list[str]) -> list[str]:
        try:
            return list(check_views(v))
        except ViewError as e:
            raise ValueError(str(e)) from e

    @model_validator(mode="after")
    def _views_of_the_rig(self) -> "DataSpec":
        names = self.rig.view_names()
        if names is not None and self.source.type == "synthetic":
            if list(self.views) != list(names[: len(self.views)]):
                raise ValueError(f"views must be the first of the {self.rig.type} rig's views "
                                 f"({', '.join(names[:3])}, ...): the slots the model takes")
        for name in ("train_views", "val_views"):
            counts = getattr(self, name)
            if counts is not None and not 1 <= counts[0] <= counts[1] <= len(self.views):
                raise ValueError(f"{name} needs 1 <= low <= high <= {len(self.views)} (the number of views), "
                                 f"got {list(counts)}")
        return self

    @field_validator("kinds", mode="before")
    @classmethod
    def _kinds(cls, v):
        if isinstance(v, str):  # kinds: procedural
            v = [v]
        if not isinstance(v, (list, tuple)):
            return v  # the list type says what is wrong
        bad = [k for k in v if not isinstance(k, str) or (k not in KNOWN_KINDS and k not in KIND_MIXES)]
        if bad:
            raise ValueError(f"unknown shape kind {bad[0]!r}; known: {', '.join(KNOWN_KINDS)} "
                             f"(or a mix: procedural, all the procedural families; procedural-train, all but the "
                             f"held-out {', '.join(HELDOUT_FAMILIES)})")
        if not v:
            raise ValueError("at least one shape kind is needed")
        return [name for k in v for name in KIND_MIXES.get(k, (k,))]


@dataclass(frozen=True)
class HeldoutSet:
    """A fixed test set of shapes or looks no training draws (``recon evaluate --split NAME``, docs/generalisation.md):
    generated with a checkpoint's own data settings but these kinds, appearance, seed and sample count."""

    summary: str
    kinds: tuple[str, ...]
    appearance: str
    seed: int
    samples: int


# Fixed once chosen, so later designs are compared on the same sets: change none of these numbers.
HELDOUT_SETS: dict[str, HeldoutSet] = {
    "heldout-families": HeldoutSet("the held-out procedural families, drawn shaded", HELDOUT_FAMILIES,
                                   DEFAULT_APPEARANCE, seed=3201, samples=300),
    "second-appearance": HeldoutSet("the eight kinds drawn with the held-out look (foreign)", SHAPE_KINDS,
                                    "foreign", seed=3202, samples=400),
}
