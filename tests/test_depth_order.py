"""The occlusion order: a person whose pixels cover another's is put in front of them, moved
only along the camera ray; people already in order, or not overlapping, are left alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from smplicit.body.depth_order import DepthOrderConfig, order_by_occlusion
from smplicit.geometry.camera import Camera, project_points
from smplicit.render.render import render_index
from smplicit.render.scene import RenderMesh
from smplicit.synth.poses import sample_pose

CAMERA = Camera.look_at(np.array([0.0, 1.2, 4.0]), (0.0, 0.9, 0.0), fov_y_deg=45.0,
                        width=256, height=192)


def _person(body, seed: int, x: float, z: float) -> np.ndarray:
    """Vertices (V, 3) of an adult standing on the floor at (x, z)."""
    shape = torch.full((1, 6), 0.5)
    shape[0, 1] = 0.7
    pose = sample_pose(np.random.default_rng(seed), arm_style="down", leg_style="stand")
    with torch.no_grad():
        v = body(shape, pose).vertices[0].numpy()
    return v + np.array([x, -v[:, 1].min(), z])


def _owned(body, people: list[np.ndarray]) -> list[np.ndarray]:
    """Each person's visible pixels, as an instance map says."""
    faces = body.faces.numpy()
    index = render_index([RenderMesh(f"p{i}", v, faces) for i, v in enumerate(people)],
                         CAMERA).mesh_index
    return [index == i for i in range(len(people))]


def _depth(v: np.ndarray) -> float:
    return float((v.mean(0) - CAMERA.center) @ CAMERA.R_array[2])


@pytest.fixture(scope="module")
def pair(anny_body):
    """A person in front (x 0, z 0.4) half hiding one behind (x 0.3, z -0.4), their pixels."""
    front, behind = _person(anny_body, 1, 0.0, 0.4), _person(anny_body, 2, 0.3, -0.4)
    owned = _owned(anny_body, [front, behind])
    assert owned[1].sum() > 500 and owned[0].sum() > 2 * owned[1].sum()
    return front, behind, owned


def test_a_person_estimated_behind_the_one_they_hide_is_put_in_front(anny_body, pair):
    front, behind, owned = pair
    wrong = front + (front.mean(0) - CAMERA.center) * 0.3  # 1.2 m farther along its ray
    assert _depth(wrong) > _depth(behind)
    shift, pairs = order_by_occlusion([wrong, behind], CAMERA, owned)
    assert [(p.front, p.behind) for p in pairs] == [(0, 1)] and pairs[0].gap_m < 0
    moved = [wrong + shift[0], behind + shift[1]]
    assert _depth(moved[0]) < _depth(moved[1]) - 0.1, [_depth(v) for v in moved]
    # Only along the ray: each centroid projects where it did.
    for before, after in zip([wrong, behind], moved, strict=True):
        uv = project_points(torch.tensor(np.stack([before.mean(0), after.mean(0)]))[None]
                            .float(), CAMERA)[0][0]
        assert float((uv[0] - uv[1]).norm()) < 0.5


def test_people_in_order_or_apart_are_not_moved(anny_body, pair):
    front, behind, owned = pair
    shift, pairs = order_by_occlusion([front, behind], CAMERA, owned)
    assert [(p.front, p.behind) for p in pairs] == [(0, 1)] and pairs[0].gap_m > 0.3
    assert not shift.any()
    apart = [_person(anny_body, 1, -0.8, 0.0), _person(anny_body, 2, 0.8, 0.0)]
    shift, pairs = order_by_occlusion(apart, CAMERA, _owned(anny_body, apart))
    assert pairs == [] and not shift.any()
    shift, _ = order_by_occlusion([front + 0.0, behind + [0, 0, 1.5]], CAMERA, owned,
                                  DepthOrderConfig(enabled=False))
    assert not shift.any()
