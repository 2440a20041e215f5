"""Makes docs/images/overview.png, the README's picture: a sample's five views beside recon's
reconstruction of them and the sample's true voxels.

    python docs/images/make_overview.py --checkpoint runs/<run>/checkpoints/best.pt \
        --sample datasets/<dataset>/samples/000193 --out docs/images/overview.png

It runs `recon reconstruct` on the sample's five images, draws the reconstruction and the true
grid with recon's own 3D viewer (`recon.core.outputs.viewer`, the one behind
`voxel_reconstruction.html`), and photographs the page with headless Chromium
(Debian: `apt-get install chromium`).
"""

from __future__ import annotations

import argparse
import html
import json
import subprocess
import tempfile
from pathlib import Path

import cv2
import numpy as np

from recon.core.outputs.viewer import voxel_figure, write_html

VIEWS = ("front", "left", "right", "back", "top")
CHROMIUM = ["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
            "--disable-quic", "--no-first-run", "--disable-background-networking",
            "--disable-component-update", "--disable-sync"]
WIDTH, HEIGHT = 1200, 440


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--sample", required=True, help="a sample folder of a recon dataset")
    parser.add_argument("--out", default="docs/images/overview.png")
    args = parser.parse_args()
    sample = Path(args.sample).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        subprocess.run(["recon", "reconstruct", "--checkpoint", args.checkpoint, "--views-dir", str(sample),
                        "--out", str(tmp / "rec"), "--format", "npy"], check=True)
        pred = np.load(tmp / "rec" / "voxels.npy").astype(bool)
        true = np.load(sample / "voxels.npy").astype(bool)
        iou = (pred & true).sum() / max((pred | true).sum(), 1)
        report = Path(args.checkpoint).resolve().parents[1] / "report.json"  # the run folder's
        model = json.loads(report.read_text())["pipeline"] if report.exists() else "the checkpoint"
        kind = json.loads((sample / "meta.json").read_text()).get("kind", "sample")
        res = true.shape[0]
        px = cv2.imread(str(sample / "front.png")).shape[0]
        views = "".join(
            f'<figure style="margin:0;text-align:center"><img src="file://{sample / (v + ".png")}" width="112" '
            f'height="112" style="image-rendering:pixelated;display:block"><figcaption>{v}</figcaption></figure>'
            for v in VIEWS)
        fig = voxel_figure({f"recon's reconstruction (IoU {iou:.2f})": pred, f"true voxels ({res}^3)": true})
        fig.update_layout(width=740, height=420, showlegend=False, margin=dict(l=0, r=0, t=30, b=0))
        fig.update_annotations(font_size=16)
        axis = dict(title="", showticklabels=False)
        camera = dict(eye=dict(x=1.5, y=-1.5, z=1.1), projection=dict(type="orthographic"))
        fig.update_scenes(camera=camera, xaxis=axis, yaxis=axis, zaxis=axis)
        style = "font-family:sans-serif;font-size:16px;padding:10px;background:white"
        page = [
            "<style>body{margin:0;overflow:hidden} .modebar{display:none !important}</style>",
            f'<div style="display:flex;gap:14px;align-items:center;{style}">',
            '<div style="width:360px"><div style="margin-bottom:6px"><b>in:</b> five views, '
            f'{px} px</div><div style="display:grid;grid-template-columns:repeat(3,112px);gap:8px">',
            views, "</div></div>",
            '<div style="font-size:40px;color:#888">&rarr;</div>',
            f'<div><div><b>out:</b> {res}^3 voxels from {html.escape(model)}, for a {html.escape(kind)} '
            'of the test split</div>', fig, "</div></div>",
        ]
        write_html(page, tmp / "page.html", title="recon")
        out = Path(args.out).resolve()
        subprocess.run(CHROMIUM + [f"--user-data-dir={tmp / 'chromium'}", f"--screenshot={out}",
                                   f"--window-size={WIDTH},{HEIGHT}", f"file://{tmp / 'page.html'}"],
                       check=True, capture_output=True)
    print(f"wrote {out} (IoU {iou:.4f} against the true voxels)")


if __name__ == "__main__":
    main()
