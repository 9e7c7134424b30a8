"""render_check's debug view of a synthetic scene from a turned camera; how the truth gets there."""

from __future__ import annotations

import json

import numpy as np
import pytest

from smplicit.benchmark.unseen import unseen_view
from smplicit.evaluation.scenes import truth_from_index
from smplicit.synth.scenes import SceneConfig, generate_scene, write_scene
from stages.discover import discover


@pytest.fixture(scope="module")
def scene(anny_body, tmp_path_factory):
    """A two-person native folder with its truth, the truth's index and the people as layers."""
    root = tmp_path_factory.mktemp("unseen") / "data"
    cfg = SceneConfig(width=192, height=144, min_people=2, max_people=2, min_garments=2,
                      max_garments=2, spp=1)
    write_scene(generate_scene("pair", 7, cfg, anny_body), root, gt_meshes=False)
    index = json.loads((root / "gt" / "pair" / "index.json").read_text())
    truth = truth_from_index(index, "pair", anny_body)
    layered = {pid: {"body": (p.body_vertices, truth.body_faces),
                     **{g.slot: (g.vertices, g.faces) for g in p.garments}}
               for pid, p in truth.people.items()}
    return root, index, truth, layered


def _person_mean(scores: dict, view: str, person: int) -> float:
    return float(np.mean([r["iou"] for r in scores["pairs"][view] if r["person"] == person]))


def test_the_truth_seen_as_its_own_fit_scores_one_from_both_cameras(scene, anny_body):
    _, index, _, layered = scene
    picture, scores = unseen_view(index, layered, {"camera": index["camera"]}, 90.0, anny_body)
    assert scores["views"]["input_truth"]["mean_iou"] == pytest.approx(1.0, abs=1e-6)
    assert scores["views"]["heldout_90"]["mean_iou"] == pytest.approx(1.0, abs=1e-6)
    for view in ("input_truth", "heldout_90"):
        pairs = scores["pairs"][view]
        assert {r["person"] for r in pairs} == set(layered)  # both people seen, every pair 1
        assert all(r["iou"] == pytest.approx(1.0) for r in pairs)
    height, width = index["camera"]["height"], index["camera"]["width"]
    assert picture.dtype == np.uint8 and picture.shape[1] > 2 * width
    assert picture.shape[0] > 2 * height  # a row per view: the input one and the turned one


def test_a_person_moved_in_depth_is_seen_from_the_side_not_from_the_front(scene, anny_body):
    _, index, truth, layered = scene
    pid = min(layered)
    axis = np.asarray(truth.camera.R_array)[2]  # the camera's viewing direction, world frame
    moved = dict(layered)
    moved[pid] = {la: (v + 0.15 * axis, f) for la, (v, f) in layered[pid].items()}
    _, scores = unseen_view(index, moved, {"camera": index["camera"]}, 90.0, anny_body)
    front, side = (_person_mean(scores, v, pid) for v in ("input_truth", "heldout_90"))
    assert front > 0.75  # 15 cm further away: a little smaller, much the same outline
    assert side < front - 0.3  # from the side, 15 cm is the garments' own width
    others = [p for p in layered if p != pid]
    assert all(_person_mean(scores, "heldout_90", p) > 0.9 for p in others)


def test_discovery_passes_the_truth_on_only_where_a_scene_has_one(scene, tmp_path):
    root, _, _, _ = scene
    (item,) = discover(root / "images").items
    assert item.inputs["ground_truth"] == root / "gt" / "pair" / "index.json"
    bare = tmp_path / "bare"
    for folder in ("images", "body_estimates", "cloth_segmentation"):
        (bare / folder).mkdir(parents=True)
        for f in (root / folder).iterdir():
            (bare / folder / f.name).write_bytes(f.read_bytes())
    (item,) = discover(bare / "images").items
    assert "ground_truth" not in item.inputs
