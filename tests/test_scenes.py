"""Synthetic scenes: determinism, labels that agree with the geometry, native JSON schema."""

from __future__ import annotations

import json

import numpy as np
import pytest

from smplicit.formats.body_estimates import BodyEstimates
from smplicit.synth.scenes import (
    GARMENT_LABEL,
    SceneConfig,
    generate_scene,
    rebuild_gt_meshes,
    write_scene,
)

SMALL = SceneConfig(width=128, height=96, max_people=3, spp=2)


@pytest.fixture(scope="module")
def scene(anny_body):
    return generate_scene("s", 7, SMALL, anny_body)


def test_deterministic_by_seed(scene, anny_body):
    again = generate_scene("s", 7, SMALL, anny_body)
    assert np.array_equal(again.cloth_segmentation, scene.cloth_segmentation)
    assert np.array_equal(again.instance_segmentation, scene.instance_segmentation)
    assert again.body_estimates.to_dict() == scene.body_estimates.to_dict()
    other = generate_scene("s", 8, SMALL, anny_body)
    assert not np.array_equal(other.cloth_segmentation, scene.cloth_segmentation)


def per_class_iou(a: np.ndarray, b: np.ndarray) -> dict[int, float]:
    out = {}
    for c in np.union1d(np.unique(a), np.unique(b)):
        if c == 0:
            continue
        inter = ((a == c) & (b == c)).sum()
        out[int(c)] = inter / ((a == c) | (b == c)).sum()
    return out


def reproject_labels(scene, gt, body, backend: str) -> np.ndarray:
    """Label map from the ground-truth meshes alone, with an independent ray caster."""
    from smplicit.render.render import render_index
    from smplicit.render.scene import RenderMesh
    from smplicit.synth.scenes import split_body

    meshes, labels = [], []
    for person in scene.people:
        verts = body(person.shape, person.pose, person.transl).vertices[0].detach().numpy()
        for label, v, f in split_body(body, verts):
            meshes.append(RenderMesh("skin", v, f))
            labels.append(label)
        for slot, _, posed, faces in gt[person.id]:
            if slot == "shoes":
                continue  # both shoe labels: checked through the rendered map's own split
            meshes.append(RenderMesh(slot, posed, faces))
            labels.append(GARMENT_LABEL[slot] if slot != "upper" else None)
    index = render_index(meshes, scene.camera, backend=backend)
    lut = np.array([255 if lab is None else lab for lab in labels], np.int64)
    return np.where(index.mesh_index >= 0, lut[np.clip(index.mesh_index, 0, None)], 0)


def test_labels_agree_with_reprojected_geometry(scene, anny_body, tmp_path):
    write_scene(scene, tmp_path, gt_meshes=True)
    index = json.loads((tmp_path / "gt" / "s" / "index.json").read_text())
    gt = rebuild_gt_meshes(index, anny_body)
    reproj = reproject_labels(scene, gt, anny_body, backend="mitsuba")
    seg = scene.cloth_segmentation.astype(np.int64)
    # Upper garments are labelled 5 (or 7 when worn open): compare as one class; shoes are
    # left out of the reprojection, so drop their pixels from both maps.
    keep = ~np.isin(seg, (18, 19))
    seg_u = np.where(np.isin(seg, (5, 7)) & (reproj == 255), 255, seg)
    scores = per_class_iou(np.where(keep, seg_u, 0), np.where(keep, reproj, 0))
    assert scores, "the scene shows nothing"
    assert min(scores.values()) >= 0.98, scores


def test_body_estimates_follow_the_schema_and_noise(scene, tmp_path):
    write_scene(scene, tmp_path, gt_meshes=False)
    est = BodyEstimates.load(tmp_path / "body_estimates" / "s.json")
    assert [p.id for p in est.people] == [p.id for p in scene.people]
    for person, truth in zip(est.people, scene.people):
        err = np.abs(np.asarray(person.pose) - truth.pose[0].numpy())
        assert 0 < np.degrees(err).mean() < 10  # a few degrees per joint
    assert set(np.unique(scene.instance_segmentation)) <= {0} | {p.id for p in est.people}


def test_a_body_whose_chest_slab_holds_no_vertex_still_dresses(anny_body):
    """Seed 500 draws a body with no vertex within 1 cm of the chest joint's height near the
    midline; the upper garment's frame then takes the nearest central vertices."""
    from smplicit.synth.garment_fitted import slab_vertices

    v = np.array([[0.0, 0.02, 0.1], [0.01, -0.03, -0.1], [0.3, 0.0, 0.0], [0.02, 0.5, 0.0]])
    assert len(slab_vertices(v, 0.0, 0.05)) == 3  # none within 1 cm: the 8 (here 3) nearest central
    # enough inside: those alone
    assert len(slab_vertices(v, 0.0, 0.05, half_y=0.05, fewest=2)) == 2
    scene = generate_scene("chest", 500, SceneConfig(max_people=3, spp=1, width=64, height=48),
                           anny_body)
    assert scene.people


def _height_above_floor(anny_body, person, joint: str, reach: float) -> float:
    """Lowest point of the posed body within ``reach`` m of a joint, above the floor (y = 0)."""
    import torch

    from smplicit.body.joints import JOINT

    with torch.no_grad():
        out = anny_body(person.shape, person.pose, person.transl)
    v, j = out.vertices[0].numpy(), out.joints[0].numpy()
    return float(v[np.linalg.norm(v - j[JOINT[joint]], axis=1) < reach, 1].min())


def test_the_as_real_set_holds_shorts_running_jumping_and_kneeling(anny_body):
    """``action_shorts``: each image's first person wears shorts, in the action its seed
    picks; a jump is off the floor, a kneel has a knee on it, a run has one foot up."""
    from smplicit.synth.poses import ACTION_LEG_STYLES
    from smplicit.synth.scenes import _draw_people

    cfg = SceneConfig(max_people=2, action_shorts=True)
    seen = {}
    for seed in (300, 301, 302):
        people, _ = _draw_people(anny_body, np.random.default_rng(seed), cfg, seed)
        first = people[0]
        kinds = {slot: g.kind for slot, g, _ in first.garments}
        assert kinds.get("pants") == "shorts" and "skirt" not in kinds, kinds
        feet = sorted(_height_above_floor(anny_body, first, f"{s}_ankle", 0.2)
                      for s in ("left", "right"))
        knees = sorted(_height_above_floor(anny_body, first, f"{s}_knee", 0.09)
                       for s in ("left", "right"))
        seen[ACTION_LEG_STYLES[seed % 3]] = (feet, knees)
    assert sorted(seen) == sorted(ACTION_LEG_STYLES)
    assert seen["jump"][0][0] > 0.04, seen["jump"]  # both feet off the floor
    assert seen["kneel"][1][0] < 0.08, seen["kneel"]  # a knee on the floor
    low, high = seen["run"][0]
    assert low < 0.02 and high > 0.15, seen["run"]  # one foot on the floor, the other up
    # Without the option the first person stands, a foot on the floor.
    plain, _ = _draw_people(anny_body, np.random.default_rng(301), SceneConfig(max_people=2), 301)
    assert _height_above_floor(anny_body, plain[0], "left_ankle", 0.2) < 0.02 or \
        _height_above_floor(anny_body, plain[0], "right_ankle", 0.2) < 0.02
