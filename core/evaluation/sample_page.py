"""``recon data show``: one sample as an offline HTML page (views, masks, voxels in 3D)."""

from __future__ import annotations

import base64
import html
import json
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from ..contracts.errors import DataError
from ..contracts.geometry import VIEW_NAMES, check_views
from ..data import layout
from ..outputs.viewer import voxel_figure, write_html

PAGE_MARK = "<!-- a sample page written by recon data show -->"  # what lets a later show replace it


def _img_tag(array: np.ndarray, caption: str) -> str:
    bgr = cv2.cvtColor(array, cv2.COLOR_RGB2BGR) if array.ndim == 3 else array
    ok, png = cv2.imencode(".png", bgr)
    data = base64.b64encode(png.tobytes()).decode("ascii")
    return (f'<figure style="display:inline-block;margin:4px;text-align:center">'
            f'<img src="data:image/png;base64,{data}" width="160" height="160" style="image-rendering:pixelated">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _page_path(root: Path, sid: str, out: str | Path | None) -> Path:
    """``out``, unless it is a file recon did not write; by default a new file in the temporary
    folder, so nothing is written into the dataset."""
    if out is None:
        fd, name = tempfile.mkstemp(prefix=f"recon-show-{root.resolve().name}-{sid}-", suffix=".html")
        os.close(fd)
        return Path(name)
    out = Path(out)
    if out.is_dir():
        raise DataError(f"--out {out} is a folder; expected the path of the page, e.g. {out / (sid + '.html')}")
    if out.exists() and not _is_own_page(out):
        raise DataError(f"--out {out} exists and is not a page recon data show wrote; choose another path")
    return out


def _is_own_page(path: Path) -> bool:
    with open(path, "rb") as f:
        return PAGE_MARK.encode() in f.read(4096)  # the mark comes right after the page's head


def show_sample(root: str | Path, sid: str, out: str | Path | None = None) -> Path:
    """Write the page of sample ``sid`` of the dataset at ``root``; return its path (default: a
    new file in the system's temporary folder). An existing ``out`` is replaced only if it is
    such a page."""
    root = Path(root)
    manifest = layout.read_manifest(root)
    views = check_views(manifest.get("views") or VIEW_NAMES)
    sample = layout.read_sample(root, sid, views, load_points=False)
    out = _page_path(root, sid, out)
    hidden = ("settings", "checksums")
    meta = html.escape(json.dumps({k: v for k, v in sample.meta.items() if k not in hidden}, sort_keys=True))
    parts = [
        PAGE_MARK,
        f"<h2>sample {html.escape(sid)} ({html.escape(str(sample.meta.get('kind', 'unknown')))})</h2>",
        "<div>" + "".join(_img_tag(sample.images[v], v) for v in views) + "</div>",
        "<div>" + "".join(_img_tag(sample.masks[v], f"{v} mask") for v in views) + "</div>",
        voxel_figure({f"voxels {sample.voxels.shape[0]}^3": sample.voxels}),
        f"<pre style='white-space:pre-wrap'>{meta}</pre>",
    ]
    write_html(parts, out, title=f"recon sample {sid}")
    return out
