"""Reading a person's images: formats, bit depths, alpha, aspect, and every way a file can be bad."""


import cv2
import numpy as np
import pytest

from recon.core import DataError
from recon.core.data import images, layout
from recon.core.data.images import ALPHA_BACKGROUND, fit_square, read_image

from support import png_claiming


def write(path, array):
    assert cv2.imwrite(str(path), array)
    return path


def test_rgb_png_comes_back_in_rgb_order(tmp_path):
    bgr = np.zeros((8, 8, 3), np.uint8)
    bgr[..., 0] = 200  # blue, in OpenCV's order
    img = read_image(write(tmp_path / "front.png", bgr))
    assert img.rgb.shape == (8, 8, 3) and (img.rgb[..., 2] == 200).all() and (img.rgb[..., 0] == 0).all()
    assert img.notes == []


@pytest.mark.parametrize("ext", [".jpg", ".bmp", ".tif", ".webp", ".ppm"])
def test_other_formats_opencv_writes_are_read(tmp_path, ext):
    bgr = np.full((16, 12, 3), 128, np.uint8)
    img = read_image(write(tmp_path / f"left{ext}", bgr))
    assert img.rgb.shape == (16, 12, 3)
    assert abs(int(img.rgb.mean()) - 128) <= 2


def test_greyscale_is_repeated_to_three_channels(tmp_path):
    grey = np.arange(64, dtype=np.uint8).reshape(8, 8)
    img = read_image(write(tmp_path / "top.png", grey))
    assert img.rgb.shape == (8, 8, 3) and all((img.rgb[..., c] == grey).all() for c in range(3))
    assert "greyscale" in img.notes[0]


def test_sixteen_bit_is_scaled_full_range(tmp_path):
    grey16 = np.array([[0, 257 * 100], [65535, 65535]], np.uint16)
    img = read_image(write(tmp_path / "back.png", grey16))
    assert img.rgb[..., 0].tolist() == [[0, 100], [255, 255]]
    assert any("16-bit" in n for n in img.notes)
    rgb16 = np.full((4, 4, 3), 65535, np.uint16)
    assert (read_image(write(tmp_path / "right.png", rgb16)).rgb == 255).all()


def test_rgba_is_composited_on_the_stated_background(tmp_path):
    bgra = np.zeros((4, 4, 4), np.uint8)
    bgra[..., 2] = 255  # red
    bgra[0, :, 3] = 255  # first row opaque, the rest transparent
    bgra[1, :, 3] = 128  # half
    img = read_image(write(tmp_path / "front.png", bgra))
    assert img.rgb[0, 0].tolist() == [255, 0, 0]
    assert img.rgb[3, 3].tolist() == list(ALPHA_BACKGROUND)
    half = np.rint(np.array([255, 0, 0]) * 128 / 255 + np.array(ALPHA_BACKGROUND) * 127 / 255)
    assert np.abs(img.rgb[1, 0] - half).max() <= 1
    assert str(ALPHA_BACKGROUND) in img.notes[0]


def test_arrays_are_taken_as_rgb():
    rgb = np.zeros((5, 5, 3), np.uint8)
    rgb[..., 0] = 9
    assert (read_image(rgb).rgb[..., 0] == 9).all()
    assert (read_image(np.ones((5, 5), np.float32)).rgb == 255).all()


def test_pad_keeps_the_whole_image_on_its_border_colour():
    rgb = np.full((20, 40, 3), 50, np.uint8)
    rgb[5:15, 15:25] = 200  # the object, in the middle
    img = fit_square(images.LoadedImage(rgb, "x"), 40, "pad")
    assert img.rgb.shape == (40, 40, 3)
    assert (img.rgb[:10] == 50).all() and (img.rgb[30:] == 50).all()  # padding took the border colour
    assert (img.rgb[15:25, 15:25] == 200).all()  # the object kept its size and centre
    assert "padded to 40x40" in img.notes[0]


def test_crop_takes_the_centre_and_resizes():
    rgb = np.zeros((20, 40, 3), np.uint8)
    rgb[:, 10:30] = 255
    img = fit_square(images.LoadedImage(rgb, "x"), 10, "crop")
    assert img.rgb.shape == (10, 10, 3) and (img.rgb == 255).all()
    assert "centre-cropped to 20x20" in img.notes[0] and "resized 20x20 to 10x10 (area)" in img.notes[1]


# Bad files: each error names the file ---------------------------------------------------------

def test_not_an_image(tmp_path):
    path = tmp_path / "front.png"
    path.write_text("this is text, not pixels")
    with pytest.raises(DataError, match=f"{path}.* is not an image"):
        read_image(path)


def test_empty_file(tmp_path):
    path = tmp_path / "left.png"
    path.write_bytes(b"")
    with pytest.raises(DataError, match=f"{path} is empty"):
        read_image(path)


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_truncated_file(tmp_path, ext):
    noise = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    whole = write(tmp_path / f"whole{ext}", noise).read_bytes()
    path = tmp_path / f"top{ext}"
    path.write_bytes(whole[: len(whole) * 2 // 3])
    with pytest.raises(DataError, match=f"{path} is truncated"):
        read_image(path)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        read_image(tmp_path / "nope.png")
    with pytest.raises(DataError, match="is a folder"):
        read_image(tmp_path)


@pytest.mark.parametrize("side, message", [
    (10000, "is 10000x10000 = 100,000,000 pixels, over the limit of 64,000,000"),
    (30000, "is too large: .*over the limit of 64,000,000"),  # beyond Pillow's own limit too
])
def test_huge_image_is_refused_from_its_header_without_decoding(tmp_path, monkeypatch, side, message):
    path = tmp_path / "front.png"
    path.write_bytes(png_claiming(side, side))
    decoded = []
    monkeypatch.setattr(images.cv2, "imdecode", lambda *a: decoded.append(a))
    with pytest.raises(DataError, match=f"{path} {message}"):
        read_image(path)
    assert decoded == []


def test_the_pixel_limit_is_a_parameter(tmp_path):
    path = write(tmp_path / "front.png", np.zeros((100, 100), np.uint8))
    with pytest.raises(DataError, match="10,000 pixels, over the limit of 9,999"):
        read_image(path, max_pixels=9_999)


def test_case_11_a_png_with_bytes_after_its_end_is_read_whole(tmp_path):
    noise = np.random.default_rng(0).integers(0, 255, (16, 16, 3), dtype=np.uint8)
    whole = write(tmp_path / "whole.png", noise).read_bytes()
    path = tmp_path / "front.png"
    path.write_bytes(whole + b"metadata a tool appended after IEND")
    rgb = noise[..., ::-1]  # cv2 wrote the array as BGR
    np.testing.assert_array_equal(read_image(path).rgb, rgb)
    root = tmp_path / "data"
    (root / layout.SAMPLES / "000000").mkdir(parents=True)
    (root / layout.SAMPLES / "000000" / "front.png").write_bytes(path.read_bytes())
    np.testing.assert_array_equal(layout.read_png(root, "000000", "front.png", colour=True), rgb)
    path.write_bytes(whole[:-2])  # the end chunk's checksum cut short
    with pytest.raises(DataError, match=f"{path} is truncated"):
        read_image(path)
