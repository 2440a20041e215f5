"""Reconstruction from a person's own images: the :class:`ReconstructionPipeline`.

>>> pipe = ReconstructionPipeline.from_checkpoint("runs/best.pt")
>>> rec = pipe.reconstruct({"front": "front.png", "left": "left.jpg", "top": "top.png"})
>>> rec.occupancy.shape, rec.weights

Everything comes from the checkpoint: the model, its views, its image size, the post-processing
chain and the threshold chosen on validation, so a reconstruction is binarised exactly as
``recon evaluate`` binarises the test split. The model is loaded once per pipeline object.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator, Mapping, Optional, Sequence, Union

import numpy as np
import torch

from ..contracts.cameras import Camera, cameras_tensor
from ..contracts.errors import CheckpointError, DataError, PipelineError, ShapeError
from ..contracts.files import read_json
from ..contracts.geometry import VIEW_NAMES
from ..contracts.images import normalize
from ..data import layout
from ..data.images import Aspect, ImageSource, LoadedImage, fit_camera, fit_square, read_image
from ..data.rigs import example_cameras
from ..model.builder import build_postproc
from ..model.inference import optimise_for_inference
from ..run.checkpoint import load_model, read_checkpoint
from ..run.device import inference_precision
from ..run.predict import forward, probabilities, turns

ViewSource = Union[ImageSource, LoadedImage]
ViewsLike = Union[Mapping[str, ViewSource], Sequence[ViewSource]]
CameraLike = Union[Camera, Mapping]  # a Camera, or its JSON form (docs/cameras.md)
CamerasLike = Union[Mapping[str, CameraLike], Sequence[CameraLike]]


@dataclass
class Prepared:
    """One sample's views, preprocessed as in training: what the model receives."""

    name: str
    views: tuple[str, ...]
    images: dict[str, LoadedImage]  # uint8 RGB at the model's image size, with notes on what was done
    tensor: torch.Tensor  # [V, 3, H, W], ImageNet-normalised
    ignored: tuple[str, ...] = ()  # views given that the model cannot take
    cameras: Optional[torch.Tensor] = None  # [V, CAMERA_DIM] for the images as resized; None: the views' table


@dataclass
class Reconstruction:
    """A reconstructed sample: ``occupancy`` bool and ``probabilities`` float32 ``[R, R, R]`` ([x, y, z])."""

    name: str
    views: tuple[str, ...]
    probabilities: np.ndarray
    occupancy: np.ndarray
    weights: Optional[dict[str, float]]  # the fuser's weight per view (None for a fuser without weights)
    threshold: float
    images: dict[str, LoadedImage] = field(repr=False, default_factory=dict)
    ignored: tuple[str, ...] = ()  # views given that the model cannot take (untrained, fixed-view fuser)

    @property
    def notes(self) -> dict[str, list[str]]:
        """Per view, what preprocessing changed (greyscale, alpha, aspect, resize)."""
        return {v: self.images[v].notes for v in self.views}


def declared_threshold(spec, payload: Mapping) -> tuple[float, str]:
    """The threshold ``recon evaluate`` binarises at, and where it comes from, without the dataset:
    a number in the pipeline's ``eval.threshold`` wins; for ``val``, the one chosen on the
    validation split and stored in the checkpoint (by training), else 0.5."""
    declared = spec.eval.threshold
    if declared != "val":
        return float(declared), "the pipeline's eval.threshold"
    if isinstance(payload.get("threshold"), (int, float)):
        source = payload.get("threshold_source", "val")
        how = "after post-processing" if source == "val" else "on the raw output, during training"
        return float(payload["threshold"]), f"chosen on the validation split {how}"
    return 0.5, "the default (the checkpoint stores no threshold chosen on validation)"


def check_threshold(value: float, where: str) -> float:
    """``value`` if it is a threshold a voxel can be judged by: a number in (0, 1) (NaN is none)."""
    if not 0.0 < value < 1.0:
        raise PipelineError(
            f"{where}: threshold {value} is not a number in (0, 1); a voxel is occupied where p >= threshold, "
            "so 0 would fill the grid and 1 or more, or nan, leave it (nearly) empty; 0.5 is the usual choice"
        )
    return value


def check_finite_weights(model: torch.nn.Module, source: str) -> None:
    """Refuse a model whose weights hold NaN or infinities: it would reconstruct every grid empty."""
    bad = [name for name, t in model.state_dict().items() if t.is_floating_point() and not torch.isfinite(t).all()]
    if bad:
        raise CheckpointError(
            f"the model in {source} has NaN or infinite values in {len(bad)} weight tensor(s) (first: {bad[0]}), "
            "so every reconstruction would come out empty; the training that wrote it diverged: use an earlier "
            "checkpoint, or train again with a lower train.lr"
        )


class ReconstructionPipeline:
    """Images of an object's views to a voxel grid, with the checkpoint's own preprocessing and post-processing."""

    def __init__(self, spec, model, threshold: float, *, aspect: Aspect = "pad", source: str = "<model>",
                 threshold_source: str = "given", optimise: bool = True, precision: Optional[str] = None):
        if model.encoder.uses_masks:
            raise ShapeError(
                f"the model in {source} has encoder {model.encoder.name!r}, which reads the views' silhouettes; "
                "reconstruction from images alone needs an encoder that reads images only"
            )
        check_finite_weights(model, source)
        turns(spec)  # eval.symmetries that the model's fuser cannot follow is refused here, not averaged wrong
        threshold = check_threshold(threshold, f"{source} ({threshold_source})")
        self.spec, self.threshold, self.aspect, self.source = spec, threshold, aspect, source
        self.threshold_source = threshold_source
        self.postproc = build_postproc(spec)
        self.image_size = spec.data.image_size
        self.trained_views = tuple(spec.data.views)
        self.device = next(model.parameters()).device
        # What the model computes in (``precision``, else the pipeline's eval.precision); its weights stay float32.
        self.precision = inference_precision(precision or spec.eval.precision, self.device)
        self.model = model.eval()
        if optimise:
            g = torch.Generator().manual_seed(0)
            example = torch.randn(1, len(self.trained_views), 3, self.image_size, self.image_size, generator=g)
            cameras = example_cameras(spec.data, 1)  # views of no table (a rig's) are checked through some
            self.model = optimise_for_inference(model, example.to(self.device), self.trained_views,
                                                cameras=None if cameras is None else cameras.to(self.device)).model

    @classmethod
    def from_checkpoint(cls, path: Union[str, Path], *, threshold: Optional[float] = None, aspect: Aspect = "pad",
                        device: Union[str, torch.device] = "cpu",
                        precision: Optional[str] = None) -> "ReconstructionPipeline":
        payload = read_checkpoint(path)
        spec, model, payload = load_model(path, payload)
        chosen, how = declared_threshold(spec, payload) if threshold is None else (float(threshold), "given")
        return cls(spec, model.to(device), chosen, aspect=aspect, source=str(path), threshold_source=how,
                   precision=precision)

    # Inputs ----------------------------------------------------------------------------------

    def named_views(self, views: ViewsLike, where: str = "the views") -> dict[str, ViewSource]:
        """A mapping view name -> source, from a mapping or from a list in the trained order."""
        if isinstance(views, Mapping):
            unknown = [v for v in views if v not in VIEW_NAMES]
            if unknown:
                raise DataError(f"{where}: unknown view {unknown[0]!r}; known views: {', '.join(VIEW_NAMES)}")
            return dict(views)
        views = list(views)
        misplaced = [(i, v) for i, v in enumerate(views[: len(self.trained_views)])
                     if _named_view(v) not in (None, self.trained_views[i])]
        if misplaced:
            i, source = misplaced[0]
            raise DataError(
                f"{where}: {Path(source).name} names the {_named_view(source)} view but is given in place {i + 1}, "
                f"the {self.trained_views[i]} view's; give a mapping view -> image, or the images in the "
                f"order {', '.join(self.trained_views)}"
            )
        if len(views) != len(self.trained_views):
            raise DataError(
                f"{where}: {len(views)} images given in order, but the model was trained on "
                f"{len(self.trained_views)} views ({', '.join(self.trained_views)}); give them all in that "
                "order, or name them (front.png, left.png, ...) to give fewer"
            )
        return dict(zip(self.trained_views, views))

    def prepare(self, views: ViewsLike, name: str = "sample", cameras: Optional[CamerasLike] = None) -> Prepared:
        """Read, check and preprocess one sample's views; the view set is checked against the fuser.

        ``cameras``: each view's camera, for its image as given (a mapping by view name, or a list
        in the views' order): then the views may be any, perspective or orthographic, for a model
        whose fuser reads cameras (``lift``); without, the views are the conventions' named ones.
        """
        if cameras is not None:
            return self._prepare_with_cameras(views, name, cameras)
        own = [v for v in self.trained_views if v not in VIEW_NAMES]
        if own:
            raise ShapeError(f"{name}: the model in {self.source} was trained on views of no table camera "
                             f"({', '.join(own[:3])}, ...): give each view's camera (--cameras; docs/cameras.md)")
        named = self.named_views(views, where=name)
        # A dataset folder holds all five views; a fixed-view fuser trained on fewer takes only its own.
        ignored = () if self.model.fuser.any_views else tuple(
            v for v in VIEW_NAMES if v in named and v not in self.trained_views)
        named = {v: s for v, s in named.items() if v not in ignored}
        # The trained order first (a fixed-view fuser needs it), then any others in the conventions' order.
        extra = tuple(v for v in VIEW_NAMES if v in named and v not in self.trained_views)
        order = tuple(v for v in self.trained_views if v in named) + extra
        try:
            self.model.check_views(order)
        except ShapeError as e:
            missing = [v for v in self.trained_views if v not in named]
            detail = f"missing view(s) {', '.join(missing)}" if missing else f"views {', '.join(order)}"
            raise ShapeError(f"{name}: {detail} for the model in {self.source}: {e}") from e
        images = {}
        for view in order:
            src = named[view]
            if not isinstance(src, LoadedImage):  # a caller (the server) may have read it already
                where = f"{name}: view {view!r}" if isinstance(src, (bytes, np.ndarray)) else None
                src = read_image(src, where)
            images[view] = fit_square(src, self.image_size, self.aspect)
        # The training loader's normalisation, on the same uint8 [V, 3, H, W] layout.
        tensor = normalize(torch.from_numpy(np.stack([images[v].rgb for v in order])).permute(0, 3, 1, 2))
        return Prepared(name, order, images, tensor, ignored)

    def _prepare_with_cameras(self, views: ViewsLike, name: str, cameras: CamerasLike) -> Prepared:
        if not self.model.fuser.uses_cameras:
            raise ShapeError(f"{name}: cameras were given, but the model in {self.source} has fuser "
                             f"{self.model.fuser.name!r}, which does not read them; its views are "
                             f"{', '.join(self.trained_views)}, named as given")
        given = list(views.items()) if isinstance(views, Mapping) else [(f"view {i}", v) for i, v in enumerate(views)]
        if isinstance(cameras, Mapping):
            missing = [v for v, _ in given if v not in cameras]
            if missing or len(cameras) != len(given):
                raise DataError(f"{name}: the cameras are named {', '.join(cameras)}, the views "
                                f"{', '.join(v for v, _ in given)}; give one camera per view, by its name")
            cams = [cameras[v] for v, _ in given]
        else:
            cams = list(cameras)
            if len(cams) != len(given):
                raise DataError(f"{name}: {len(given)} views and {len(cams)} cameras; give one camera per view")
        if not self.model.fuser.any_views and len(given) != len(self.trained_views):
            raise ShapeError(f"{name}: the model in {self.source} takes exactly {len(self.trained_views)} views")
        # The fuser reads the views through their cameras, in any order and number: slots by position.
        slots = tuple(f"view_{i:02d}" for i in range(len(given)))
        images, fitted = {}, []
        for slot, (label, src), camera in zip(slots, given, cams):
            where = f"{name}: view {label!r}"
            camera = camera if isinstance(camera, Camera) else Camera.from_json(camera, f"{where}: its camera")
            if not isinstance(src, LoadedImage):
                src = read_image(src, where if isinstance(src, (bytes, np.ndarray)) else None)
            fitted.append(fit_camera(camera, *src.rgb.shape[:2], self.image_size, self.aspect))
            images[slot] = fit_square(src, self.image_size, self.aspect)
        tensor = normalize(torch.from_numpy(np.stack([images[v].rgb for v in slots])).permute(0, 3, 1, 2))
        return Prepared(name, slots, images, tensor, (), cameras_tensor(fitted))

    # The model -------------------------------------------------------------------------------

    @torch.inference_mode()
    def run(self, tensor: torch.Tensor, views: Sequence[str],
            cameras: Optional[torch.Tensor] = None) -> tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
        """A batch ``[B, V, 3, H, W]`` (and its cameras ``[B, V, CAMERA_DIM]``) to (probabilities,
        occupancy, weights ``[B, V]`` or None)."""
        batch = {"images": tensor.to(self.device), "views": tuple(views),
                 "cameras": None if cameras is None else cameras.to(self.device)}
        probs, out = probabilities(lambda b: forward(self.model, b, self.precision), batch, self.spec.eval.symmetries)
        probs = probs.cpu().numpy()
        occupancy = self.postproc(probs, self.threshold)
        weights = None if out.weights is None else out.weights.float().cpu().numpy()
        return probs, occupancy, weights

    def _reconstructions(self, batch: list[Prepared]) -> list[Reconstruction]:
        views = batch[0].views
        cameras = None if batch[0].cameras is None else torch.stack([p.cameras for p in batch])
        probs, occupancy, weights = self.run(torch.stack([p.tensor for p in batch]), views, cameras)
        out = []
        for i, p in enumerate(batch):
            # One number per view, also from fusers that weigh each voxel or channel ([B, V, ...]).
            w = None if weights is None else dict(zip(views, weights[i].reshape(len(views), -1).mean(1).tolist()))
            out.append(Reconstruction(p.name, views, probs[i], occupancy[i], w, self.threshold, p.images, p.ignored))
        return out

    def reconstruct(self, views: ViewsLike, name: str = "sample",
                    cameras: Optional[CamerasLike] = None) -> Reconstruction:
        """One sample: views as a mapping name -> path/bytes/array, or a list in the trained order;
        with ``cameras`` (one per view), any views the model's fuser can read through them."""
        return self._reconstructions([self.prepare(views, name, cameras)])[0]

    def reconstruct_many(self, samples: Iterable[tuple[str, ViewsLike]], batch_size: int = 8,
                         on_batch: Optional[Callable[[int], None]] = None) -> Iterator[Reconstruction]:
        """Many samples ``(name, views)``, batched through the model; samples with the same views
        share a batch. ``on_batch(n)`` is called after each batch of ``n`` (a progress bar)."""
        pending: list[Prepared] = []
        for name, views in samples:
            prepared = self.prepare(views, name)
            if pending and (prepared.views != pending[0].views or len(pending) == batch_size
                            or (prepared.cameras is None) != (pending[0].cameras is None)):
                yield from self._flush(pending, on_batch)
                pending = []
            pending.append(prepared)
        if pending:
            yield from self._flush(pending, on_batch)

    def _flush(self, batch: list[Prepared], on_batch) -> list[Reconstruction]:
        out = self._reconstructions(batch)
        if on_batch:
            on_batch(len(batch))
        return out


# Finding views on disk -------------------------------------------------------------------------

def views_in_folder(folder: Path) -> dict[str, Path]:
    """The view images of a folder, named by file stem (``front.png``, ``Top.JPG``); other files are ignored."""
    found: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        view = path.stem.lower()
        if path.is_file() and view in VIEW_NAMES:
            if view in found:
                raise DataError(f"duplicate view name {view!r} in {folder}: {found[view].name} and {path.name}; "
                                "keep one")
            found[view] = path
    return found


def _named_view(source) -> Optional[str]:
    """The view a file's name gives (``front.png``, ``Top.JPG``), or None (bytes, arrays, other names)."""
    if not isinstance(source, (str, Path)):
        return None
    view = Path(source).stem.lower()
    return view if view in VIEW_NAMES else None


def views_from_files(files: Sequence[Union[str, Path]]) -> Union[dict[str, Path], list[Path]]:
    """Files named by view (``front.*``, ...) as a mapping; files none of which is named by view
    as a list, to be taken in the trained order. Some named and some not is refused: the named
    ones would silently land on another view."""
    paths = [Path(f) for f in files]
    unnamed = [p for p in paths if _named_view(p) is None]
    if unnamed and len(unnamed) < len(paths):
        named = [p for p in paths if _named_view(p) is not None]
        raise DataError(
            f"--views mixes files named by view ({', '.join(p.name for p in named)}) with others "
            f"({', '.join(p.name for p in unnamed)}); name every file by its view ({', '.join(VIEW_NAMES)}, any "
            "image extension) or none of them, to have them taken in the model's order"
        )
    if unnamed:
        return paths
    named: dict[str, Path] = {}
    for p in paths:
        view = _named_view(p)
        if view in named:
            raise DataError(f"duplicate view name {view!r}: {named[view]} and {p}; give each view once")
        named[view] = p
    return named


def views_with_cameras(files: Sequence[Union[str, Path]], cameras_file: Union[str, Path]
                       ) -> tuple[dict[str, Path], dict[str, Mapping]]:
    """Image files and a cameras.json naming each by its file name or stem (docs/cameras.md): the
    views and their cameras, by file name."""
    path = Path(cameras_file)
    raw = read_json(path, what="an object mapping each image's file name to its camera",
                    missing=f"the cameras file {path} does not exist")
    views = {Path(f).name: Path(f) for f in files}
    cameras = {}
    for name, image in views.items():
        key = name if name in raw else image.stem if image.stem in raw else None
        if key is None:
            raise DataError(f"{path} has no camera for {name} (keys: {', '.join(raw) or 'none'}); "
                            "name each image's camera by its file name or stem")
        cameras[name] = raw[key]
    unused = sorted(set(raw) - {n for n in views} - {v.stem for v in views.values()})
    if unused:
        raise DataError(f"{path} has cameras for {', '.join(unused)}, which are not among the images given")
    return views, cameras


def samples_in(root: Union[str, Path]) -> list[tuple[str, dict[str, Path]]]:
    """The samples under ``root``: the root itself when it holds view images, else the dataset
    layout's ``samples/<id>/``, else every subfolder holding view images."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root} is not a folder; expected one holding front.png, left.png, ... or sample folders")
    own = views_in_folder(root)
    if own:
        return [(root.name, own)]
    parent = root / layout.SAMPLES if (root / layout.SAMPLES).is_dir() else root
    samples = [
        (d.name, views_in_folder(d)) for d in sorted(parent.iterdir()) if d.is_dir() and not d.name.startswith(".")
    ]
    samples = [(name, views) for name, views in samples if views]
    if not samples:
        raise DataError(
            f"{root} holds no view images: expected files named by view ({', '.join(VIEW_NAMES)}, any image "
            "extension) in it, in its subfolders, or in samples/<id>/ as in a dataset"
        )
    return samples
