"""report.html and report.json as files: offline, one plotly.js, the samples drawn, no NaN in JSON."""

from __future__ import annotations

import json
import math

from recon.core.cli import main
from recon.core.evaluation.report import write_json


def test_report_html_is_one_offline_page(tiny_run, tmp_path):
    assert main(["evaluate", "--run", str(tiny_run), "--out", str(tmp_path), "--quiet"]) == 0
    page = (tmp_path / "report.html").read_text()
    assert page.count("plotly.js v") == 1  # the library's banner: embedded once
    assert '<script src="http' not in page and "<script src='http" not in page
    assert page.count("<img src=\"data:image/png;base64,") == 2 * 5  # two samples, five views each
    for heading in ("training", "confusion", "IoU per shape kind", "ground truth", "reconstruction"):
        assert heading in page


def test_report_json_writes_undefined_values_as_null(tmp_path):
    write_json({"metrics": {"chamfer_l1": math.nan, "iou": 0.5}, "rows": [math.inf]}, tmp_path / "r.json")
    assert json.loads((tmp_path / "r.json").read_text()) == {
        "metrics": {"chamfer_l1": None, "iou": 0.5},
        "rows": [None],
    }
