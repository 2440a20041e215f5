"""The evaluation report: ``report.json`` (numbers) and ``report.html`` (one offline page with the
training curves, the confusion matrix, IoU per shape kind, and test samples in 3D)."""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any, Sequence

import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ..data import layout
from ..outputs.viewer import voxel_figure, write_html
from ..run.files import json_safe, write_text_atomically

# The metrics every table shows, in order, with their labels (and units where they have one).
STANDARD_METRICS: tuple[tuple[str, str], ...] = (
    ("iou", "IoU"),
    ("iou_pooled", "IoU (pooled)"),
    ("voxel_accuracy", "voxel accuracy"),
    ("chamfer_l1", "Chamfer L1 (unit cube)"),
    ("chamfer_l2", "Chamfer L2 (unit cube)"),
    ("chamfer_l1_voxels", "Chamfer L1 (voxels)"),
    ("fscore_1pct", "F-Score@1%"),
    ("precision_occupied", "precision (occupied)"),
    ("recall_occupied", "recall (occupied)"),
    ("f1_occupied", "F1 (occupied)"),
    ("macro_f1", "F1 (macro)"),
    ("weighted_f1", "F1 (weighted)"),
)


def write_json(report: dict[str, Any], path: Path) -> None:
    """JSON has no NaN: undefined values (a Chamfer distance with one empty grid) become null."""
    write_text_atomically(path, json.dumps(json_safe(report), indent=2) + "\n")


def _fmt(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.4f}" if isinstance(value, float) else str(value)


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(c))}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _metrics_table(report: dict[str, Any]) -> str:
    post, raw = report["metrics"], report["raw"]
    rows = [(label, post.get(key), raw.get(key)) for key, label in STANDARD_METRICS]
    rows += [
        (f"IoU of the {name.replace('_', '-')} predictor", t["iou"], t["iou"]) for name, t in report["trivial"].items()
    ]
    return _table(["metric", f"after post-processing ({report['postproc']})", "raw (threshold only)"], rows)


def _curves(records: Sequence[dict[str, Any]]) -> go.Figure:
    epochs = [r["epoch"] for r in records]
    fig = make_subplots(rows=1, cols=3, subplot_titles=("loss", "loss terms (train)", "validation"))
    fig.add_trace(go.Scatter(x=epochs, y=[r["loss"] for r in records], name="train loss"), row=1, col=1)
    fig.add_trace(go.Scatter(x=epochs, y=[r["val_loss"] for r in records], name="val loss"), row=1, col=1)
    for term in records[0].get("terms", {}):
        fig.add_trace(go.Scatter(x=epochs, y=[r["terms"][term] for r in records], name=term), row=1, col=2)
    fig.add_trace(go.Scatter(x=epochs, y=[r["val_iou"] for r in records], name="val IoU"), row=1, col=3)
    fig.add_trace(go.Scatter(x=epochs, y=[r["val_accuracy"] for r in records], name="val accuracy"), row=1, col=3)
    fig.update_xaxes(title_text="epoch")
    fig.update_layout(height=380, title="training")
    return fig


def _confusion(cm: Sequence[Sequence[int]]) -> go.Figure:
    total = sum(map(sum, cm)) or 1
    labels = ["empty", "occupied"]
    text = [[f"{v}<br>{v / total:.1%}" for v in row] for row in cm]
    fig = go.Figure(
        go.Heatmap(z=cm, x=labels, y=labels, text=text, texttemplate="%{text}", colorscale="Blues", showscale=False)
    )
    fig.update_layout(
        title="confusion (voxels, after post-processing)",
        xaxis_title="predicted",
        yaxis_title="ground truth",
        yaxis_autorange="reversed",
        height=380,
        width=460,
    )
    return fig


def _per_kind(per_kind: dict[str, dict[str, Any]], raw: dict[str, dict[str, Any]]) -> go.Figure:
    kinds = list(per_kind)
    fig = go.Figure(
        [
            go.Bar(x=kinds, y=[per_kind[k]["iou"] for k in kinds], name="after post-processing"),
            go.Bar(x=kinds, y=[raw.get(k, {}).get("iou") for k in kinds], name="raw"),
        ]
    )
    fig.update_layout(title="IoU per shape kind", yaxis_range=[0, 1], barmode="group", height=380)
    return fig


def _views_strip(root: Path, sid: str, views: Sequence[str]) -> str:
    cells = []
    for view in views:
        path = root / layout.SAMPLES / sid / layout.image_file(view)
        if not path.is_file():
            continue
        data = base64.b64encode(path.read_bytes()).decode()
        cells.append(
            f'<figure><img src="data:image/png;base64,{data}" alt="{view}"><figcaption>{view}</figcaption></figure>'
        )
    return f'<div class="views">{"".join(cells)}</div>'


_STYLE = """<style>
body { font-family: system-ui, sans-serif; margin: 1.5em; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
td, th { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
td:first-child, th:first-child { text-align: left; }
.views { display: flex; gap: 0.5em; }
.views img { width: 128px; height: 128px; image-rendering: pixelated; }
figure { margin: 0; text-align: center; }
.warning { background: #fff3cd; border: 1px solid #e0b000; padding: 0.5em 0.8em; }
</style>"""


def write_html_report(
    report: dict[str, Any],
    records: Sequence[dict[str, Any]],
    examples,
    data_root: Path,
    views: Sequence[str],
    path: Path,
) -> None:
    """``report.html``: ``records`` are the run's metrics.jsonl lines, ``examples`` the samples to draw."""
    title = f"recon report: {report.get('pipeline', '')} on {report['split']}"
    t = report["threshold_info"]
    parts: list[Any] = [
        _STYLE,
        f"<h1>{html.escape(title)}</h1>",
        f"<p>{report['samples']} samples of {html.escape(str(data_root))}; threshold {t['threshold']:.3g} "
        f"({'chosen on the validation split' if t['source'] == 'val' else 'declared in the pipeline'}); "
        f"checkpoint {html.escape(str(report.get('checkpoint', '')))}</p>",
        *([f"<p>held-out set {html.escape(report['split'])}: {html.escape(report['heldout']['summary'])} (kinds "
           f"{html.escape(', '.join(report['heldout']['kinds']))}; appearance {report['heldout']['appearance']}; "
           f"seed {report['heldout']['seed']}; docs/generalisation.md)</p>"] if "heldout" in report else []),
        *(f'<p class="warning"><b>warning:</b> {html.escape(w)}</p>' for w in report.get("warnings", [])),
        "<h2>metrics</h2>",
        _metrics_table(report),
        "<h2>threshold sweep (mean IoU)</h2>",
        _table(
            ["threshold", "raw", "after post-processing"],
            [(k, v, report["sweep"]["postproc"].get(k)) for k, v in report["sweep"]["raw"].items()],
        ),
    ]
    if len(report["per_views"]) > 1:
        parts += [
            "<h2>IoU by number of views</h2>",
            _table(["views", "IoU"], [(", ".join(v["views"]), v["iou"]) for v in report["per_views"].values()]),
        ]
    if "hull" in report:
        hull = report["hull"]
        parts += [
            "<h2>beside the visual hull of the true masks</h2>",
            _table(["kind", "model IoU", "hull IoU", "lead"],
                   [("all", report["metrics"]["iou"], hull["iou"], hull["lead"])]
                   + [(kind, v["model"], v["hull"], v["lead"]) for kind, v in hull["per_kind"].items()]),
        ]
    if records:
        parts.append(_curves(records))
    parts += [_confusion(report["confusion"]), _per_kind(report["per_kind"], report["raw"]["per_kind"])]
    if examples:
        parts.append(f"<h2>{report['split']} samples: views, ground truth and reconstruction</h2>")
    for ex in examples:
        parts += [
            f"<h3>sample {ex.id} ({html.escape(ex.kind)}), IoU {ex.iou:.3f}</h3>",
            _views_strip(data_root, ex.id, views),
            voxel_figure({"ground truth": ex.truth, "reconstruction": ex.occupancy}),
        ]
    write_html(parts, path, title=title)
