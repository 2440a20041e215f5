"""The plotly viewer: exposed faces only, cube scenes, and pages that need no network."""

import re
from html.parser import HTMLParser

import numpy as np
import plotly.graph_objects as go
import pytest

from recon.core.contracts.grids import exposed_faces
from recon.core.outputs.viewer import voxel_figure, voxel_trace, write_html


def ball(res, radius):
    c = (np.indices((res,) * 3) + 0.5) / res - 0.5
    return (c**2).sum(axis=0) < radius**2


class TagCollector(HTMLParser):
    """Records the start tags and checks that html, head and body open and close in order."""

    def __init__(self):
        super().__init__()
        self.tags, self.stack, self.mismatched = [], [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag in ("html", "head", "body", "script", "div"):
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if tag in ("html", "head", "body", "script", "div"):
            if not self.stack or self.stack.pop() != tag:
                self.mismatched.append(tag)


def test_trace_draws_two_triangles_per_exposed_face():
    voxels = ball(16, 0.4)
    trace = voxel_trace(voxels, name="gt", color="red", opacity=0.5)
    assert isinstance(trace, go.Mesh3d)
    assert len(trace.i) == len(trace.j) == len(trace.k) == 2 * len(exposed_faces(voxels)[0])
    assert (trace.name, trace.color, trace.opacity) == ("gt", "red", 0.5)
    assert max(map(max, (trace.x, trace.y, trace.z))) <= 0.5


def test_figure_has_one_cube_scene_per_grid():
    fig = voxel_figure({"ground truth": ball(8, 0.4), "reconstruction": ball(8, 0.3)}, title="sample 000001")
    assert [t.name for t in fig.data] == ["ground truth", "reconstruction"]
    assert fig.data[0].scene == "scene" and fig.data[1].scene == "scene2"
    for scene in (fig.layout.scene, fig.layout.scene2):
        assert scene.aspectmode == "cube"
        assert list(scene.xaxis.range) == list(scene.yaxis.range) == list(scene.zaxis.range) == [-0.5, 0.5]
    assert [a.text for a in fig.layout.annotations] == ["ground truth", "reconstruction"]


def test_figure_needs_a_grid():
    with pytest.raises(ValueError):
        voxel_figure({})


def test_page_embeds_plotly_once_and_loads_nothing_from_the_network(tmp_path):
    fig = voxel_figure({"a": ball(8, 0.4)})
    path = tmp_path / "report.html"
    write_html(["<h1>Report &amp; metrics</h1>", fig, voxel_figure({"b": ball(8, 0.3)})], path, title="a < b")
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    parser = TagCollector()
    parser.feed(text)
    parser.close()
    assert not parser.mismatched and not parser.stack
    tags = [t for t, _ in parser.tags]
    assert tags[:2] == ["html", "head"] and tags.count("body") == 1 and "h1" in tags
    assert not [a for t, a in parser.tags if t == "script" and "src" in a], "no external script"
    assert not re.search(r"<(script|link)[^>]*(src|href)=[\"']?https?:", text)
    # plotly.js (several MB) is embedded exactly once, with the first figure.
    assert len(text) > 1_000_000
    assert text.count("Plotly.newPlot") == 2
    assert text.count("plotly.js v") == 1
    assert "<title>a &lt; b</title>" in text


def test_a_single_figure_can_be_written(tmp_path):
    path = tmp_path / "one.html"
    write_html(voxel_figure({"a": ball(8, 0.4)}), path)
    assert path.read_text(encoding="utf-8").count("Plotly.newPlot") == 1
