"""The run report: built from a real run of render_check over three items, one of which fails."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from test_render_check import (
    check_graph,
    make_inputs,
    scene_layers,
    write_item_inputs,
)

from pipeline import Runner
from smplicit.render import RenderMesh
from stages.report import SUMMARY_FORMAT, write_report


@pytest.fixture(scope="module")
def run_out(tmp_path_factory):
    """OUT of a run over ``good`` (exact fit), ``shifted`` (person 1's upper moved: flagged)
    and ``broken`` (a layer with out-of-range faces: render_check fails)."""
    root = tmp_path_factory.mktemp("report")
    shifted = scene_layers()
    upper = shifted[1]["upper"]
    shifted[1]["upper"] = RenderMesh("upper", upper.vertices + np.float32([0.3, 0, 0]),
                                     upper.faces)
    broken = make_inputs()
    broken["layered_meshes"]["p1__upper__f"] = broken["layered_meshes"]["p1__upper__f"] + 100
    items = [write_item_inputs(root / "in" / "good", make_inputs()),
             write_item_inputs(root / "in" / "shifted", make_inputs(shifted)),
             write_item_inputs(root / "in" / "broken", broken)]
    out = root / "out"
    summary = Runner(check_graph(), out, items).run()
    assert summary.failed_items == ("broken",), summary.table()
    return out, summary, [item.name for item in items]


SKIPPED = [("lonely.png", "no body estimate: expected body_estimates/lonely.json")]


def test_report_page(run_out):
    out, summary, items = run_out
    html_path, json_path = write_report(out, summary, items, skipped=SKIPPED)
    assert html_path == out / "report.html" and json_path == out / "summary.json"
    page = html_path.read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>") and "IoU per image, person and garment" in page
    assert "<table" in page and ">good<" in page and ">shifted<" in page
    assert 'class="flag"' in page  # the shifted upper
    assert "face indices must lie in" in page and "render_check" in page  # the failure
    assert "lonely.png" in page and "no body estimate" in page
    sources = re.findall(r'<img src="([^"]+)"', page)
    assert sorted(sources) == sorted(f"{item}/render_check/{name}.png"
                                     for item in ("good", "shifted")
                                     for name in ("overlay", "side_view"))
    assert all((out / src).is_file() for src in sources)
    assert not re.search(r'(src|href)="(https?:|/)', page)  # self-contained, relative only
    assert not list(out.glob("*.tmp-*"))


def test_summary_json(run_out):
    out, summary, items = run_out
    _, json_path = write_report(out, summary, items, skipped=SKIPPED)
    data = json.loads(json_path.read_text())
    assert data["format"] == SUMMARY_FORMAT and data["items"] == items
    good, shifted = data["images"]["good"], data["images"]["shifted"]
    assert good["mean_iou"] >= 0.99 and good["num_flagged"] == 0
    assert shifted["people"]["1"]["garments"]["upper"]["flagged"] is True
    assert data["num_garments"] == 12 and data["num_flagged"] == 1
    assert data["flagged"] == [{"item": "shifted", "person": 1, "garment": "upper",
                                "iou": shifted["people"]["1"]["garments"]["upper"]["iou"],
                                "reason": "iou below threshold"}]
    ious = [g["iou"] for img in (good, shifted) for p in img["people"].values()
            for g in p["garments"].values()]
    assert data["mean_iou"] == pytest.approx(np.mean(ious), abs=1e-6)
    assert data["mean_iou_per_class"]["upper"] == pytest.approx(
        (good["people"]["1"]["garments"]["upper"]["iou"]
         + shifted["people"]["1"]["garments"]["upper"]["iou"]) / 2, abs=1e-6)
    assert set(data["mean_iou_per_class"]) == {"upper", "coat", "pants", "skirt", "hair",
                                               "shoes"}
    assert data["images"]["broken"]["checked"] is False
    [failure] = data["failed"]
    assert failure["item"] == "broken" and failure["stage"] == "render_check"
    assert failure["status"] == "failed" and "face indices" in failure["error"]
    assert data["skipped_inputs"] == [{"image": "lonely.png", "reason": SKIPPED[0][1]}]
    assert data["status_counts"] == {"ran": 2, "failed": 1}
    assert data["timings"]["run_seconds"] > 0
    assert set(data["timings"]["stage_seconds"]) == {"good", "shifted", "broken"}


def test_report_from_disk_only_and_unknown_item(run_out):
    """Without a RunSummary the manifests give the failures; an item with no output folder
    is listed as unchecked rather than breaking the report."""
    out, _, items = run_out
    _, json_path = write_report(out, None, [*items, "never_ran"])
    data = json.loads(json_path.read_text())
    assert [f["item"] for f in data["failed"]] == ["broken"]
    assert data["images"]["never_ran"] == {
        "checked": False, "problem": "no render_check output", "mean_iou": None,
        "num_garments": 0, "num_flagged": 0, "side_view_error": None, "people": {},
        "people_left_out": [], "registration": {}}
    assert data["status_counts"] is None and data["timings"]["run_seconds"] is None
    assert data["num_flagged"] == 1
    page = (out / "report.html").read_text()
    assert "never_ran" in page and "no render_check output" in page


def test_report_of_an_empty_run(tmp_path):
    html_path, json_path = write_report(tmp_path, None, [])
    data = json.loads(json_path.read_text())
    assert data["mean_iou"] is None and data["num_garments"] == 0 and data["failed"] == []
    assert "no garment was scored" in html_path.read_text()
