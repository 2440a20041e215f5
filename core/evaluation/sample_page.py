"""``recon data show``: one sample as an offline HTML page (views, masks, voxels in 3D)."""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import cv2
import numpy as np

from ..contracts.geometry import VIEW_NAMES, check_views
from ..data import layout
from ..outputs.viewer import voxel_figure, write_html


def _img_tag(array: np.ndarray, caption: str) -> str:
    bgr = cv2.cvtColor(array, cv2.COLOR_RGB2BGR) if array.ndim == 3 else array
    ok, png = cv2.imencode(".png", bgr)
    data = base64.b64encode(png.tobytes()).decode("ascii")
    return (f'<figure style="display:inline-block;margin:4px;text-align:center">'
            f'<img src="data:image/png;base64,{data}" width="160" height="160" style="image-rendering:pixelated">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def show_sample(root: str | Path, sid: str, out: str | Path | None = None) -> Path:
    """Write the page of sample ``sid`` of the dataset at ``root``; return its path
    (default: ``<root>/show-<id>.html``)."""
    root = Path(root)
    manifest = layout.read_manifest(root)
    views = check_views(manifest.get("views") or VIEW_NAMES)
    sample = layout.read_sample(root, sid, views, load_points=False)
    out = Path(out) if out else root / f"show-{sid}.html"
    meta = html.escape(json.dumps({k: v for k, v in sample.meta.items() if k != "settings"}, sort_keys=True))
    parts = [
        f"<h2>sample {html.escape(sid)} ({html.escape(str(sample.meta.get('kind', 'unknown')))})</h2>",
        "<div>" + "".join(_img_tag(sample.images[v], v) for v in views) + "</div>",
        "<div>" + "".join(_img_tag(sample.masks[v], f"{v} mask") for v in views) + "</div>",
        voxel_figure({f"voxels {sample.voxels.shape[0]}^3": sample.voxels}),
        f"<pre style='white-space:pre-wrap'>{meta}</pre>",
    ]
    write_html(parts, out, title=f"recon sample {sid}")
    return out
