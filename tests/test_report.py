"""The run report: built from a real run of render_check over three items, one of which fails,
and from copies of that run's folders with the other stages' files added by hand."""

from __future__ import annotations

import csv
import html
import json
import re
import shutil
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pytest
from test_render_check import (
    check_graph,
    make_inputs,
    scene_layers,
    write_item_inputs,
)

from pipeline import Runner
from pipeline.artifacts import read_artifact, write_artifact
from smplicit.render import RenderMesh
from stages.report import RESULTS_NAME, SUMMARY_FORMAT, write_report
from stages.report_pages import LIST_CAP
from stages.results_table import RESULTS_COLUMNS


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


def _links(page: Path) -> list[str]:
    """Every href and src of ``page``, fragments dropped, unescaped and percent-decoded."""
    return [unquote(html.unescape(link).split("#")[0])
            for link in re.findall(r'(?:src|href)="([^"]+)"', page.read_text(encoding="utf-8"))]


def _assert_links_resolve(page: Path) -> list[str]:
    links = _links(page)
    assert links, page
    assert not [link for link in links if re.match(r"(https?:|/)", link)]  # relative only
    missing = [link for link in links if link and not (page.parent / link).exists()]
    assert not missing, (page, missing)
    return links


def test_report_front_page_and_pages(run_out):
    out, summary, items = run_out
    html_path, json_path = write_report(out, summary, items, skipped=SKIPPED)
    assert html_path == out / "report.html" and json_path == out / "summary.json"
    front = html_path.read_text(encoding="utf-8")
    assert front.startswith("<!DOCTYPE html>") and "IoU per garment class" in front
    assert "face indices must lie in" in front and "render_check" in front  # the failure
    assert "lonely.png" in front and "no body estimate" in front
    assert ">shifted</a>" in front and 'class="flag"' in front  # the flagged upper, linked
    assert "<img" not in front  # pictures are on the pages only
    links = _assert_links_resolve(html_path)
    assert "report/page-0001.html" in links and RESULTS_NAME in links
    page = out / "report" / "page-0001.html"
    assert sorted(p.name for p in page.parent.iterdir()) == ["page-0001.html"]
    text = page.read_text(encoding="utf-8")
    assert 'id="item-good"' in text and 'id="item-broken"' in text and 'class="flag"' in text
    assert "face indices must lie in" in text  # the broken card says why it has no picture
    sources = re.findall(r'<img[^>]* src="([^"]+)"', text)
    assert sorted(sources) == [f"../{item}/render_check/thumbnail.jpg"
                               for item in ("good", "shifted")]
    links = _assert_links_resolve(page)
    for item in ("good", "shifted"):
        for name in ("overlay.png", "side_view.png"):
            assert f"../{item}/render_check/{name}" in links
    assert "../report.html" in links
    assert not list(out.rglob("*.tmp-*"))


def test_pages_link_up_and_stale_pages_go(run_out, tmp_path):
    """page_size=2 over 5 images: 3 pages linked to each other and to the front page; a page 4
    of an earlier, larger run is removed; an image without a thumbnail shows its overlay; a
    name that needs escaping in a URL and in HTML still links."""
    out = _copy_run(run_out[0], tmp_path)
    odd = "odd name & #1"
    shutil.copytree(out / "good", out / odd)
    (out / "shifted" / "render_check" / "thumbnail.jpg").unlink()  # as written by version 3
    stale = out / "report" / "page-0004.html"
    stale.parent.mkdir()
    stale.write_text("an earlier run's page")
    (out / "report" / "page-notes.html").write_text("not a page: kept")
    items = [*run_out[2], odd, "never_ran"]
    html_path, json_path = write_report(out, None, items, page_size=2)
    pages = sorted(p.name for p in (out / "report").glob("page-*.html"))
    assert pages == ["page-0001.html", "page-0002.html", "page-0003.html", "page-notes.html"]
    assert json.loads(json_path.read_text())["pages"] == [f"report/{p}" for p in pages[:3]]
    front_links = _assert_links_resolve(html_path)
    assert sorted({link for link in front_links if link.startswith("report/")}) == [
        f"report/{p}" for p in pages[:3]]
    assert 'href="report/page-0002.html#item-broken"' in html_path.read_text()  # the failure
    seen = []
    for k, name in enumerate(pages[:3], start=1):
        page = out / "report" / name
        links = _assert_links_resolve(page)
        assert "../report.html" in links
        assert (f"page-{k - 1:04d}.html" in links) == (k > 1)
        assert (f"page-{k + 1:04d}.html" in links) == (k < 3)
        seen += [unquote(html.unescape(anchor)) for anchor in
                 re.findall(r'<section class="card" id="item-([^"]+)"', page.read_text())]
    assert seen == items
    second = (out / "report" / "page-0001.html").read_text()
    assert '<img class="full" src="../shifted/render_check/overlay.png"' in second
    assert 'src="../good/render_check/thumbnail.jpg"' in second
    third = (out / "report" / "page-0003.html").read_text()
    assert "no render_check output" in third
    assert 'id="item-odd%20name%20%26%20%231"' in (out / "report" / "page-0002.html").read_text()


def test_front_page_lists_are_capped(tmp_path):
    skipped = [(f"img_{k:05d}.png", "no body estimate") for k in range(LIST_CAP + 5)]
    html_path, json_path = write_report(tmp_path, None, [], skipped=skipped)
    front = html_path.read_text()
    assert f"Skipped inputs ({LIST_CAP + 5})" in front
    assert f"the first {LIST_CAP} of {LIST_CAP + 5}" in front
    assert "img_00199.png" in front and "img_00200.png" not in front
    assert len(json.loads(json_path.read_text())["skipped_inputs"]) == LIST_CAP + 5
    rows = _read_results(tmp_path)
    assert len(rows) == LIST_CAP + 5 and rows[-1]["image"] == "img_00204.png"


# -- results.csv -------------------------------------------------------------------------------
def _read_results(out: Path) -> list[dict[str, str]]:
    with open(out / RESULTS_NAME, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == RESULTS_COLUMNS
        return list(reader)


def _copy_run(out: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "out"
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns("report", "report.html",
                                                             "summary.json", RESULTS_NAME))
    return copy


def _fake_check(item: Path, people: list) -> None:
    write_artifact(item / "render_check" / "render_check.json", "json",
                   {"format": "smplicit-render-check/1", "people": people, "mean_iou": None,
                    "num_garments": 0, "num_flagged": 0, "flags": []})


def test_results_table_of_a_real_run(run_out):
    out, summary, items = run_out
    write_report(out, summary, items, skipped=SKIPPED)
    rows = _read_results(out)
    assert {r["image"] for r in rows} == {*items, "lonely.png"}  # every image accounted for
    for item in ("good", "shifted"):
        check = read_artifact(out / item / "render_check" / "render_check.json", "json")
        expected = {(str(p["id"]), g): e for p in check["people"]
                    for g, e in p["garments"].items()}
        mine = {(r["person"], r["class"]): r for r in rows if r["image"] == item}
        assert set(mine) == set(expected) and len(expected) == 6
        for key, entry in expected.items():
            row = mine[key]
            assert float(row["iou"]) == pytest.approx(entry["iou"], abs=1e-9)
            assert row["flagged"] == ("true" if entry["flagged"] else "false")
            assert row["overlay"] == f"{item}/render_check/overlay.png"
            assert row["mesh"] == "" and row["loss"] == ""  # no mesh_layers / fit_garments here
            assert float(row["image_seconds"]) > 0 and row["fit_seconds"] == ""
    flagged = [(r["image"], r["person"], r["class"]) for r in rows if r["status"] == "flagged"]
    assert flagged == [("shifted", "1", "upper")]
    assert sum(r["status"] == "ok" for r in rows) == 11
    [broken] = [r for r in rows if r["image"] == "broken"]
    assert broken["status"] == "failed" and broken["person"] == broken["class"] == ""
    assert broken["reason"].startswith("render_check failed: ")
    assert "face indices must lie in" in broken["reason"] and "\n" not in broken["reason"]
    [lonely] = [r for r in rows if r["image"] == "lonely.png"]
    assert lonely["status"] == "skipped_input" and lonely["reason"] == SKIPPED[0][1]
    data = json.loads((out / "summary.json").read_text())
    assert data["results_table"] == RESULTS_NAME
    assert data["result_status_counts"] == {"ok": 11, "flagged": 1, "failed": 1,
                                            "skipped_input": 1}


def test_results_table_fits_misses_and_people_left_out(run_out, tmp_path):
    """The other stages' files, written by hand beside a real render_check output: fits by
    person and class, a garment fit_garments could not fit, people left out, a mesh, an
    image without people."""
    out = _copy_run(run_out[0], tmp_path)
    good = out / "good"
    check = read_artifact(good / "render_check" / "render_check.json", "json")
    skirt = check["people"][1]["garments"]["skirt"]  # as render_check scores a missing layer
    skirt.update(fit_pixels=0, intersection=0, union=skirt["input_pixels"], iou=0.0,
                 flagged=True, reason="missing in fit", in_fit=False)
    write_artifact(good / "render_check" / "render_check.json", "json", check)
    write_artifact(good / "fit_garments" / "garment_fits.json", "json", {
        "format": "smplicit-garment-fits/1", "people": [
            {"id": 1, "garments": [{"class": "upper", "loss": 0.0125, "initial_loss": 0.05,
                                    "iterations": 40, "z_cut": [0.1234567891, -2.0],
                                    "z_style": [1e-7, 3.0, 0.5]}], "not_fitted": []},
            {"id": 2, "garments": [], "not_fitted": [
                {"class": "skirt", "reason": "no sample point lands on it"},
                {"class": "hair", "reason": "no weights for the hair cluster"}]}]})
    write_artifact(good / "body_registration" / "estimated_bodies.json", "json", {
        "people": [{"id": 1}, {"id": 2}],
        "unusable_detections": [{"detection_index": 4, "reason": "no prediction"}],
        "merged_detections": [], "dropped": [{"id": 3, "detection_index": 2,
                                              "reason": "score 0.1 under 0.5"}]})
    write_artifact(good / "body_refinement" / "bodies.json", "json",
                   {"left_out": [{"id": 5, "detection_index": 3, "reason": "spectator"}]})
    (good / "mesh_layers").mkdir()
    (good / "mesh_layers" / "layered_meshes.npz").write_bytes(b"stand-in")
    _fake_check(out / "empty", people=[])
    _fake_check(out / "bare", people=[{"id": 1, "garments": {}, "mean_iou": None}])
    write_report(out, None, ["good", "empty", "bare", "never_ran"])
    rows = _read_results(out)
    by_key = {(r["image"], r["person"], r["class"], r["status"]): r for r in rows}
    upper = by_key[("good", "1", "upper", "ok")]
    assert (upper["loss"], upper["initial_loss"], upper["iterations"]) == ("0.0125", "0.05", "40")
    assert upper["z_cut"] == "0.123457 -2" and upper["z_style"] == "1e-07 3 0.5"
    assert upper["mesh"] == "good/mesh_layers/layered_meshes.npz"
    missed = by_key[("good", "2", "skirt", "missed")]
    assert missed["iou"] == "0.0" and missed["reason"] == (
        "missing in fit: no sample point lands on it")
    hair = by_key[("good", "2", "hair", "missed")]  # not fitted, not scored: still a row
    assert hair["iou"] == "" and hair["reason"] == "no weights for the hair cluster"
    left = [(r["person"], r["detection_index"], r["reason"]) for r in rows
            if r["status"] == "left_out"]
    assert left == [("", "4", "no prediction"), ("3", "2", "score 0.1 under 0.5"),
                    ("5", "3", "spectator")]
    assert all(r["class"] == "" for r in rows if r["status"] == "left_out")
    assert [(r["person"], r["class"]) for r in rows if r["image"] == "empty"] == [("", "")]
    assert by_key[("empty", "", "", "no_people")]
    assert by_key[("bare", "1", "", "no_garments")]
    assert by_key[("never_ran", "", "", "unchecked")]["reason"] == "no render_check output"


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
    front = (out / "report.html").read_text()
    assert "Not checked, no failure (1)" in front and "no render_check output" in front
    assert 'href="report/page-0001.html#item-never_ran"' in front
    card = (out / "report" / "page-0001.html").read_text()
    assert 'id="item-never_ran"' in card and "no render_check output" in card


def test_report_of_an_empty_run(tmp_path):
    html_path, json_path = write_report(tmp_path, None, [])
    data = json.loads(json_path.read_text())
    assert data["mean_iou"] is None and data["num_garments"] == 0 and data["failed"] == []
    assert "no garment was scored" in html_path.read_text()
