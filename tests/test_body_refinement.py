"""Body refinement on the silhouette: a perturbed pose moves back onto the true body's
pixels; the stage keeps the estimate, reports both image terms, and can be turned off."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from smplicit.body.silhouette_fit import SilhouetteFitConfig, refine_to_silhouette
from smplicit.camera import Camera
from smplicit.render.render import render_index
from smplicit.render.scene import RenderMesh
from smplicit.synth.poses import sample_pose

CAMERA = Camera.look_at(np.array([0.0, 1.0, 3.0]), (0.0, 0.9, 0.0), fov_y_deg=50.0,
                        width=200, height=160)


def _silhouette(body, shape, pose, transl) -> np.ndarray:
    with torch.no_grad():
        v = body(shape, pose, transl).vertices[0].numpy()
    return render_index([RenderMesh("b", v, body.faces.numpy())], CAMERA).mesh_index >= 0


def _iou(a, b) -> float:
    return float((a & b).sum() / (a | b).sum())


@pytest.fixture(scope="module")
def scene(anny_body):
    rng = np.random.default_rng(4)
    shape = torch.full((1, 6), 0.5)
    shape[0, 1] = 0.7  # an adult
    pose = sample_pose(rng, arm_style="down", leg_style="walk", turn=0.2)
    with torch.no_grad():
        lowest = float(anny_body(shape, pose).vertices[0, :, 1].min())
    transl = torch.tensor([[0.0, -lowest, 0.0]])
    noisy = pose + torch.from_numpy(rng.normal(0, np.radians(4), pose.shape)).float()
    return shape, pose, transl, noisy, _silhouette(anny_body, shape, pose, transl)


def test_refinement_moves_a_noisy_pose_onto_the_silhouette(anny_body, one_thread, scene):
    shape, pose, transl, noisy, mask = scene
    result = refine_to_silhouette(anny_body, shape, noisy, transl, CAMERA, ~mask, mask)
    before = _iou(_silhouette(anny_body, shape, noisy, transl), mask)
    after = _iou(_silhouette(anny_body, shape, result.pose, result.transl), mask)
    with torch.no_grad():
        truth = anny_body(shape, pose, transl).vertices[0]
        err0 = (anny_body(shape, noisy, transl).vertices[0] - truth).norm(dim=1).mean()
        err1 = (anny_body(shape, result.pose, result.transl).vertices[0] - truth).norm(
            dim=1).mean()
    assert after > before + 0.2 and after > 0.8, (before, after)  # measured 0.56 -> 0.85
    assert err1 < err0, (float(err0), float(err1))
    assert result.outside_px[1] < result.outside_px[0]
    assert result.cover_px[1] < result.cover_px[0]


def test_refinement_off_or_without_pixels_keeps_the_estimate(anny_body, scene):
    shape, _, transl, noisy, mask = scene
    off = refine_to_silhouette(anny_body, shape, noisy, transl, CAMERA, ~mask, mask,
                               SilhouetteFitConfig(iterations=0))
    empty = refine_to_silhouette(anny_body, shape, noisy, transl, CAMERA, ~mask,
                                 np.zeros_like(mask))
    for r in (off, empty):
        assert torch.equal(r.pose, noisy) and torch.equal(r.transl, transl)
