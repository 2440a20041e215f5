"""Helpers the tests share: the tiny pipeline that the training, evaluation, report and compare tests
run (its dataset and run folder are fixtures in conftest.py), untrained checkpoints and small
datasets for reconstruction, and files made to test what readers refuse."""

from __future__ import annotations

import json
import struct
import textwrap
import urllib.error
import urllib.request
import uuid
import zlib
from pathlib import Path

import cv2
import numpy as np
import torch

from recon.core import build_model, load_pipeline
from recon.core.contracts.geometry import VIEW_NAMES, voxel_centres
from recon.core.data import layout
from recon.core.data.generator import Settings, generate_sample
from recon.core.run.checkpoint import save_checkpoint

# 24 samples (12 train, 6 val, 6 test), 32 px views, 16^3 grids, timm's test_resnet: seconds per epoch.
TINY = [
    "data.samples=24", "data.resolution=16", "data.image_size=32", "data.points=64", "data.num_workers=0",
    "data.split={train: 0.5, val: 0.25, test: 0.25}",
    "model.encoder.type=timm", "model.encoder.params={model: test_resnet, weights: none}",
    "model.fuser.params.hidden=32",
    "model.decoder.params={resolution: 16, hidden: 64, base: 8, channels: [8, 4]}",
    "train.epochs=2", "train.batch_size=4", "train.accumulation_steps=2", "train.lr=0.001", "train.device=cpu",
    "eval.batch_size=4", "eval.report_samples=2",
    "eval.precision=float32",  # the same figures on a CPU with native bfloat16, where auto would take it
]


def tiny_spec(*extra: str):
    return load_pipeline("enhanced_pix2vox_cpu", TINY + list(extra))


# The visual hull (nothing to train) on the tiny dataset.
TINY_HULL = [
    "data.resolution=16", "data.image_size=32", "data.samples=24", "data.points=64", "data.num_workers=0",
    "data.split={train: 0.5, val: 0.25, test: 0.25}", "train.device=cpu", "eval.batch_size=4", "eval.precision=float32",
]


# An untrained CPU-pipeline model at 32 px and 32^3, for the reconstruction and serve tests.
UNTRAINED = [
    "data.image_size=32", "data.resolution=32", "model.decoder.params.resolution=32",
    "model.decoder.params.hidden=32", "model.fuser.params.hidden=16", "data.num_workers=0", "eval.precision=float32",
]


def make_checkpoint(path: Path, fuser: str = "attention", **extra) -> Path:
    torch.manual_seed(0)
    spec = load_pipeline("enhanced_pix2vox_cpu", UNTRAINED + [f"model.fuser.type={fuser}"])
    return save_checkpoint(path, spec=spec, model=build_model(spec), **extra)


def make_dataset(root: Path, count: int = 3) -> Path:
    settings = Settings.of(load_pipeline("enhanced_pix2vox_cpu", UNTRAINED).data)
    for i in range(count):
        layout.write_sample(root, generate_sample(settings, i))
    ids = [layout.sample_id(i) for i in range(count)]
    layout.write_manifest(root, {"views": list(VIEW_NAMES), "split": {"train": [], "val": [], "test": ids}})
    return root


def png_claiming(width: int, height: int) -> bytes:
    """A PNG whose header says ``width`` x ``height`` (with a valid CRC), followed by a tiny image's data."""
    small = cv2.imencode(".png", np.zeros((2, 2), np.uint8))[1].tobytes()
    ihdr = struct.pack(">II", width, height) + small[24:29]
    chunk = b"IHDR" + ihdr
    return small[:8] + struct.pack(">I", 13) + chunk + struct.pack(">I", zlib.crc32(chunk)) + small[33:]


def make_distribution(root, name, version, module, source, entry_name=None):
    """A real installed distribution on sys.path: a package plus its .dist-info with entry points."""
    (root / f"{module}.py").write_text(textwrap.dedent(source))
    info = root / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(f"[recon.plugins]\n{entry_name or module} = {module}\n")


def solid_ball(r, centre=(0.0, 0.1, -0.05), radius=0.3):
    x, y, z = np.moveaxis(voxel_centres(r), -1, 0)
    return (x - centre[0]) ** 2 + (y - centre[1]) ** 2 + (z - centre[2]) ** 2 < radius ** 2


TIMEOUT = 60  # seconds a test waits on the local server


def multipart(files: list[tuple[str, str, bytes]]) -> tuple[bytes, str]:
    """A form of ``(field, file name, bytes)`` parts, in order (so a field may repeat)."""
    boundary = uuid.uuid4().hex
    body = b""
    for field, name, data in files:
        body += (
            (
                f'--{boundary}\r\nContent-Disposition: form-data; name="{field}"; filename="{name}"\r\n'
                "Content-Type: application/octet-stream\r\n\r\n"
            ).encode()
            + data
            + b"\r\n"
        )
    return body + f"--{boundary}--\r\n".encode(), f"multipart/form-data; boundary={boundary}"


def post(server, files) -> tuple[int, dict]:
    body, content_type = multipart(files)
    request = urllib.request.Request(server.url + "reconstruct", data=body, headers={"Content-Type": content_type})
    try:
        with urllib.request.urlopen(request, timeout=TIMEOUT) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())
