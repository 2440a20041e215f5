"""Training-time augmentation of the samples, as configured by :class:`AugmentSpec`.

A whole sample may be turned by a symmetry of its views (:meth:`Augmenter.turn`); then each view
is augmented on its own, its mask moving with it through the geometric transforms (but colour
jitter ``per: sample`` draws its factors once for all the views).
All randomness comes from one ``torch.Generator`` (the global one when None, which a DataLoader
seeds per worker from ``torch.manual_seed``), so a run is repeatable.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torchvision.transforms.v2 import InterpolationMode
from torchvision.transforms.v2 import functional as F

from ..config.data import AugmentSpec
from ..contracts.geometry import view_symmetries
from .render import background, to_uint8


def _uniform(g: torch.Generator | None, low: float, high: float) -> float:
    return low + (high - low) * float(torch.rand((), generator=g))


def _happens(g: torch.Generator | None, p: float) -> bool:
    return p > 0 and float(torch.rand((), generator=g)) < p


def _jitter(image: torch.Tensor, brightness: float, contrast: float, saturation: float, hue: float) -> torch.Tensor:
    image = F.adjust_brightness(image, brightness)
    image = F.adjust_contrast(image, contrast)
    image = F.adjust_saturation(image, saturation)
    return F.adjust_hue(image, hue)


class Augmenter:
    def __init__(self, spec: AugmentSpec):
        self.spec = spec

    def turn(self, views: tuple[str, ...], images: torch.Tensor, masks: torch.Tensor, voxels: np.ndarray,
             points: np.ndarray, generator: torch.Generator | None = None):
        """The whole sample turned by a random symmetry of its views (``symmetries``): images
        ``[V, 3, H, W]``, masks ``[V, H, W]``, voxels ``[R, R, R]`` and points ``[P, 3]``, in that order."""
        if not _happens(generator, self.spec.symmetries.p):
            return images, masks, voxels, points
        turns = view_symmetries(views)
        turn = turns[int(torch.randint(len(turns), (), generator=generator))]
        return (turn.views(images).contiguous(), turn.views(masks).contiguous(),
                np.ascontiguousarray(turn.grid(voxels)), turn.points(points))

    def __call__(self, images: torch.Tensor, masks: torch.Tensor,
                 generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``images`` uint8 ``[V, 3, H, W]``, ``masks`` bool ``[V, H, W]``; returns both augmented."""
        shared = None
        if self.spec.color_jitter.per == "sample" and _happens(generator, self.spec.color_jitter.p):
            shared = self._jitter_factors(generator)
        pairs = [self._view(images[v], masks[v], generator, shared) for v in range(images.shape[0])]
        return torch.stack([p[0] for p in pairs]), torch.stack([p[1] for p in pairs])

    def _view(self, image: torch.Tensor, mask: torch.Tensor, g,
              jitter: tuple[float, float, float, float] | None) -> tuple[torch.Tensor, torch.Tensor]:
        s = self.spec
        m = mask[None].to(torch.uint8)
        if _happens(g, s.background_swap.p):
            # Swap before any geometric step, while the mask still matches the pixels exactly.
            kinds = s.background_swap.kinds
            kind = kinds[int(torch.randint(len(kinds), (), generator=g))]
            rng = np.random.default_rng(int(torch.randint(2**62, (), generator=g)))
            h, w = image.shape[-2:]
            new = background(kind, max(h, w), rng)[:h, :w]
            new = torch.from_numpy(to_uint8(new)).permute(2, 0, 1)
            image = torch.where(m.bool(), image, new)
        if s.color_jitter.per == "view" and _happens(g, s.color_jitter.p):
            jitter = self._jitter_factors(g)
        if jitter is not None:
            image = _jitter(image, *jitter)
        if _happens(g, s.rotation.p):
            angle = _uniform(g, -s.rotation.degrees, s.rotation.degrees)
            image, m = F.rotate(image, angle), F.rotate(m, angle)
        if _happens(g, s.affine.p):
            a = s.affine
            size = image.shape[-1]
            shift = [round(_uniform(g, -a.translate, a.translate) * size) for _ in range(2)]
            scale, shear = _uniform(g, *a.scale), _uniform(g, -a.shear, a.shear)
            image = F.affine(image, angle=0.0, translate=shift, scale=scale, shear=[shear, 0.0])
            m = F.affine(m, angle=0.0, translate=shift, scale=scale, shear=[shear, 0.0])
        if _happens(g, s.resized_crop.p):
            image, m = self._crop(image, m, g)
        if _happens(g, s.erasing.p):
            image = self._erase(image, g)
        return image, m[0].bool()

    def _jitter_factors(self, g) -> tuple[float, float, float, float]:
        """Brightness, contrast and saturation factors and a hue shift, drawn in that order."""
        c = self.spec.color_jitter
        return (_uniform(g, max(0.0, 1 - c.brightness), 1 + c.brightness),
                _uniform(g, max(0.0, 1 - c.contrast), 1 + c.contrast),
                _uniform(g, max(0.0, 1 - c.saturation), 1 + c.saturation),
                _uniform(g, -c.hue, c.hue))

    def _crop(self, image: torch.Tensor, m: torch.Tensor, g) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.spec.resized_crop
        h, w = image.shape[-2:]
        area = h * w * _uniform(g, *c.scale)
        ratio = math.exp(_uniform(g, math.log(c.ratio[0]), math.log(c.ratio[1])))
        ch = min(h, max(1, round(math.sqrt(area / ratio))))
        cw = min(w, max(1, round(math.sqrt(area * ratio))))
        top = int(torch.randint(h - ch + 1, (), generator=g))
        left = int(torch.randint(w - cw + 1, (), generator=g))
        image = F.resized_crop(image, top, left, ch, cw, [h, w], antialias=True)
        m = F.resized_crop(m, top, left, ch, cw, [h, w], interpolation=InterpolationMode.NEAREST)
        return image, m

    def _erase(self, image: torch.Tensor, g) -> torch.Tensor:
        e = self.spec.erasing
        h, w = image.shape[-2:]
        area = h * w * _uniform(g, *e.scale)
        ratio = math.exp(_uniform(g, math.log(e.ratio[0]), math.log(e.ratio[1])))
        eh = min(h, max(1, round(math.sqrt(area * ratio))))
        ew = min(w, max(1, round(math.sqrt(area / ratio))))
        top = int(torch.randint(h - eh + 1, (), generator=g))
        left = int(torch.randint(w - ew + 1, (), generator=g))
        noise = torch.randint(0, 256, (3, eh, ew), generator=g, dtype=torch.uint8)
        return F.erase(image, top, left, eh, ew, noise)
