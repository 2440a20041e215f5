"""Interactive 3D views of voxel grids with plotly, as pages that open without a network.

A grid is drawn as the blocky mesh of its exposed faces (:func:`exposed_faces_mesh`), never as
one cube per voxel: a solid 64^3 object has about 10^4 exposed faces but up to 2.6 * 10^5
voxels, so the page stays small and turns smoothly.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Mapping, Sequence, Union

import plotly.graph_objects as go
from plotly.subplots import make_subplots

from .mesh import exposed_faces_mesh

PathLike = Union[str, Path]

PALETTE: tuple[str, ...] = ("#4c78a8", "#f58518", "#54a24b", "#e45756", "#72b7b2", "#b279a2")

CUBE_RANGE = [-0.5, 0.5]


def voxel_trace(voxels, name: str = "voxels", color: str = PALETTE[0], opacity: float = 1.0) -> go.Mesh3d:
    """A Mesh3d of the grid's exposed faces (two triangles each), in world coordinates."""
    vertices, faces = exposed_faces_mesh(voxels)
    return go.Mesh3d(
        x=vertices[:, 0], y=vertices[:, 1], z=vertices[:, 2],
        i=faces[:, 0], j=faces[:, 1], k=faces[:, 2],
        name=name, color=color, opacity=opacity,
        flatshading=True,  # welded vertices would otherwise smooth the cube edges away
        hoverinfo="name",
        showlegend=True,
    )


def _cube_scene() -> dict:
    axis = dict(range=CUBE_RANGE, autorange=False)
    return dict(
        xaxis=dict(axis, title="x"), yaxis=dict(axis, title="y"), zaxis=dict(axis, title="z"),
        aspectmode="cube",
    )


def voxel_figure(grids: Mapping[str, object], title: str | None = None) -> go.Figure:
    """One 3D scene per grid, side by side and titled by its key (e.g. ground truth, reconstruction).

    Every scene shows the whole cube ``[-0.5, 0.5]^3`` with equal aspect, so sizes compare.
    """
    if not grids:
        raise ValueError("voxel_figure needs at least one grid")
    names = list(grids)
    fig = make_subplots(rows=1, cols=len(names), specs=[[{"type": "scene"}] * len(names)], subplot_titles=names)
    for col, name in enumerate(names, start=1):
        fig.add_trace(voxel_trace(grids[name], name=name, color=PALETTE[(col - 1) % len(PALETTE)]), row=1, col=col)
        fig.update_layout({f"scene{col if col > 1 else ''}": _cube_scene()})
    fig.update_layout(title=title, height=520, margin=dict(l=10, r=10, t=60 if title else 40, b=10))
    return fig


def write_html(
    parts: Union[go.Figure, str, Sequence[Union[go.Figure, str]]], path: PathLike, title: str = "recon"
) -> None:
    """Write figures and HTML fragments, in order, as one self-contained page.

    plotly.js is embedded once, with the first figure, so the page opens offline; strings are
    inserted as they are (headings, tables of metrics).
    """
    if isinstance(parts, (go.Figure, str)):
        parts = [parts]
    body, embedded = [], False
    for part in parts:
        if isinstance(part, go.Figure):
            body.append(part.to_html(full_html=False, include_plotlyjs=not embedded))
            embedded = True
        else:
            body.append(part)
    page = (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n</head>\n<body>\n" + "\n".join(body) + "\n</body>\n</html>\n"
    )
    Path(path).write_text(page, encoding="utf-8")
