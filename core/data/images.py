"""Reading a person's own images, whatever they are, into the 8-bit RGB the model was trained on.

Anything OpenCV decodes is accepted: any size and aspect, greyscale, RGBA, 16-bit or float.
Every image is checked before it is decoded (empty, not an image, too many pixels: a small
compressed file can decode to gigabytes) and after (truncated), and every error names the
file. What reading changed is returned as notes, so the user is told, not surprised.

The header is read with Pillow (a dependency of torchvision), which parses dimensions without
decoding pixels; OpenCV decodes, as in the rest of recon.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Union

import cv2
import numpy as np

from ..contracts.cameras import Camera
from ..contracts.errors import DataError
from ..contracts.images import IMAGENET_MEAN
from .layout import PNG_SIGNATURE, png_is_whole

# 64 megapixels: beyond any camera a person would photograph an object with, and a 3-channel
# 16-bit decode of it still fits in 400 MB.
MAX_PIXELS = 64_000_000

# Transparent pixels become the colour the encoder sees as zero after ImageNet normalisation:
# the training backgrounds are random colours and patterns, so no one of them is "the" training
# background, and the mean is the least informative choice.
ALPHA_BACKGROUND = tuple(int(round(255 * m)) for m in IMAGENET_MEAN)  # (124, 116, 104)

Aspect = Literal["pad", "crop"]
ImageSource = Union[str, Path, bytes, np.ndarray]

JPEG_SOI, JPEG_EOI = b"\xff\xd8", b"\xff\xd9"


@dataclass
class LoadedImage:
    """An image as read: uint8 RGB ``[H, W, 3]``, where it came from, and what reading changed."""

    rgb: np.ndarray
    where: str
    notes: list[str] = field(default_factory=list)


def _check_before_decoding(data: bytes, where: str, max_pixels: int) -> None:
    """Refuse an empty file, a non-image, or more than ``max_pixels``, from the header alone."""
    from PIL import Image as PILImage
    from PIL import UnidentifiedImageError

    if not data:
        raise DataError(f"{where} is empty (0 bytes); expected an image file such as a PNG")
    too_large = f"over the limit of {max_pixels:,} (a guard against decompression bombs); resize it first"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PILImage.DecompressionBombWarning)  # our own limit decides
            with PILImage.open(io.BytesIO(data)) as im:
                width, height = im.size
    except PILImage.DecompressionBombError as e:  # Pillow's own, higher, limit
        raise DataError(f"{where} is too large: {e}; {too_large}") from e
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as e:
        raise DataError(
            f"{where} is not an image recon can read ({len(data)} bytes, no PNG, JPEG, BMP, TIFF, WebP, "
            "GIF, PNM or JPEG 2000 header); expected an image file such as a PNG"
        ) from e
    if width * height > max_pixels:
        raise DataError(f"{where} is {width}x{height} = {width * height:,} pixels, {too_large}")


def _is_truncated(data: bytes) -> bool:
    # Decoders fill a truncated PNG's or JPEG's missing rows silently; their end markers tell.
    if data.startswith(PNG_SIGNATURE):
        return not png_is_whole(data)
    if data.startswith(JPEG_SOI):
        return JPEG_EOI not in data[-64:]  # some writers pad after the end marker
    return False


def to_uint8(array: np.ndarray, where: str, notes: list[str]) -> np.ndarray:
    """Scale 16-bit or float pixels to 8 bits, full range to full range."""
    if array.dtype == np.uint8:
        return array
    if array.dtype == np.uint16:
        notes.append("16-bit scaled to 8-bit")
        return np.rint(array / 257.0).astype(np.uint8)
    if np.issubdtype(array.dtype, np.floating):
        notes.append("floating-point values clipped to [0, 1] and scaled to 8-bit")
        return np.rint(np.clip(np.nan_to_num(array), 0.0, 1.0) * 255.0).astype(np.uint8)
    raise DataError(f"{where} has pixels of type {array.dtype}; expected 8-bit, 16-bit or float")


def to_rgb(array: np.ndarray, where: str, bgr: bool) -> LoadedImage:
    """Any ``[H, W]``, ``[H, W, 1|3|4]`` array to uint8 RGB; ``bgr`` says the channel order (OpenCV's)."""
    array = np.asarray(array)
    notes: list[str] = []
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[..., 0]
    if array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] not in (3, 4)) or 0 in array.shape:
        raise DataError(f"{where} has shape {array.shape}; expected [H, W] greyscale, [H, W, 3] RGB or [H, W, 4] RGBA")
    array = to_uint8(array, where, notes)
    if array.ndim == 2:
        notes.append("greyscale repeated to 3 channels")
        return LoadedImage(np.repeat(array[..., None], 3, axis=2), where, notes)
    if bgr:
        array = array[..., [2, 1, 0, 3][: array.shape[2]]]
    if array.shape[2] == 4:
        alpha = array[..., 3:].astype(np.float32) / 255.0
        if alpha.min() < 1.0:
            notes.append(f"transparency composited on RGB {ALPHA_BACKGROUND} (the ImageNet mean colour)")
        background = np.asarray(ALPHA_BACKGROUND, np.float32)
        array = np.rint(array[..., :3] * alpha + background * (1.0 - alpha)).astype(np.uint8)
    return LoadedImage(np.ascontiguousarray(array), where, notes)


def decode_image(data: bytes, where: str, max_pixels: int = MAX_PIXELS) -> LoadedImage:
    """Check and decode an image file's bytes; errors name ``where``."""
    _check_before_decoding(data, where, max_pixels)
    array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if array is None or _is_truncated(data):
        raise DataError(f"{where} is truncated or corrupt ({len(data)} bytes): it could not be decoded whole")
    if array.ndim == 2 or array.shape[2] in (1, 3, 4):
        return to_rgb(array, where, bgr=True)
    raise DataError(f"{where} decodes to shape {array.shape}; expected greyscale, RGB or RGBA")


def read_image(source: ImageSource, where: str | None = None, max_pixels: int = MAX_PIXELS) -> LoadedImage:
    """An image from a file path, a file's bytes, or an array (RGB order, as numpy users hold them)."""
    if isinstance(source, np.ndarray):
        return to_rgb(source, where or "<array>", bgr=False)
    if isinstance(source, bytes):
        return decode_image(source, where or "<bytes>", max_pixels)
    path = Path(source)
    try:
        data = path.read_bytes()
    except FileNotFoundError as e:
        raise DataError(f"{path} does not exist; expected an image file") from e
    except IsADirectoryError as e:
        raise DataError(f"{path} is a folder; expected an image file") from e
    return decode_image(data, where or str(path), max_pixels)


def _border_colour(rgb: np.ndarray) -> np.ndarray:
    border = np.concatenate([rgb[0], rgb[-1], rgb[:, 0], rgb[:, -1]])
    return np.median(border, axis=0).round().astype(np.uint8)


def square_window(height: int, width: int, aspect: Aspect = "pad") -> tuple[int, int, int]:
    """``(top, left, side)`` of the square :func:`fit_square` makes of an image: negative offsets
    where it pads, positive where it crops."""
    if aspect == "pad":
        side = max(height, width)
        return -((side - height) // 2), -((side - width) // 2), side
    side = min(height, width)
    return (height - side) // 2, (width - side) // 2, side


def fit_camera(camera: Camera, height: int, width: int, size: int, aspect: Aspect = "pad") -> Camera:
    """The camera of an image after :func:`fit_square`: the same square window, then the resize."""
    if (camera.width, camera.height) != (width, height):
        raise DataError(f"a camera of a {camera.width}x{camera.height} image was given for a {width}x{height} one")
    top, left, side = square_window(height, width, aspect)
    return camera.cropped(left, top, side, side).resized(size, size)


def fit_square(image: LoadedImage, size: int, aspect: Aspect = "pad") -> LoadedImage:
    """Resize to ``size`` x ``size``, as training images are; a non-square image is first padded
    on its own border colour (so nothing of the object is lost: each view covers the whole cube)
    or centre-cropped. The note says which."""
    rgb = image.rgb
    h, w = rgb.shape[:2]
    notes = list(image.notes)
    if h != w:
        top, left, side = square_window(h, w, aspect)
        if aspect == "pad":
            colour = _border_colour(rgb)
            top, left = -top, -left
            rgb = cv2.copyMakeBorder(rgb, top, side - h - top, left, side - w - left, cv2.BORDER_CONSTANT,
                                     value=[int(c) for c in colour])
            notes.append(f"{w}x{h} padded to {side}x{side} on its border colour RGB {tuple(int(c) for c in colour)}")
        else:
            rgb = rgb[top:top + side, left:left + side]
            notes.append(f"{w}x{h} centre-cropped to {side}x{side}")
    if rgb.shape[0] != size:
        # The interpolation of the training loader (MultiViewDataset), so both resize alike.
        notes.append(f"resized {rgb.shape[0]}x{rgb.shape[0]} to {size}x{size} (area)")
        rgb = cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA)
    return LoadedImage(np.ascontiguousarray(rgb), image.where, notes)

