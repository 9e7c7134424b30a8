"""Body refinement on the silhouette: a perturbed pose moves back onto the true body's
pixels; the stage keeps the estimate, reports both image terms, and can be turned off."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from smplicit.body.silhouette_fit import (
    SilhouetteFitConfig,
    SilhouetteTargets,
    refine_to_silhouette,
)
from smplicit.geometry.camera import Camera, project_points
from smplicit.render.render import render_index
from smplicit.render.scene import RenderMesh
from smplicit.synth.poses import sample_pose

CAMERA = Camera.look_at(np.array([0.0, 1.0, 3.0]), (0.0, 0.9, 0.0), fov_y_deg=50.0,
                        width=200, height=160)


def _silhouette(body, shape, pose, transl, camera=CAMERA) -> np.ndarray:
    with torch.no_grad():
        v = body(shape, pose, transl).vertices[0].numpy()
    return render_index([RenderMesh("b", v, body.faces.numpy())], camera).mesh_index >= 0


def _iou(a, b) -> float:
    return float((a & b).sum() / (a | b).sum())


def _standing(body, seed: int, **style):
    """An adult's shape, a pose (``sample_pose`` styles) and the translation that puts the
    lowest vertex on the floor; and the seeded generator, for what the test draws next."""
    rng = np.random.default_rng(seed)
    shape = torch.full((1, 6), 0.5)
    shape[0, 1] = 0.7  # an adult
    pose = sample_pose(rng, **style)
    with torch.no_grad():
        lowest = float(body(shape, pose).vertices[0, :, 1].min())
    return shape, pose, torch.tensor([[0.0, -lowest, 0.0]]), rng


@pytest.fixture(scope="module")
def scene(anny_body):
    shape, pose, transl, rng = _standing(anny_body, 4, arm_style="down", leg_style="walk",
                                         turn=0.2)
    noisy = pose + torch.from_numpy(rng.normal(0, np.radians(4), pose.shape)).float()
    return shape, pose, transl, noisy, _silhouette(anny_body, shape, pose, transl)


def test_refinement_moves_a_noisy_pose_onto_the_silhouette(anny_body, one_thread, scene):
    shape, pose, transl, noisy, mask = scene
    result = refine_to_silhouette(anny_body, shape, noisy, transl, CAMERA,
                                  SilhouetteTargets(~mask, mask))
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
    off = refine_to_silhouette(anny_body, shape, noisy, transl, CAMERA,
                               SilhouetteTargets(~mask, mask), SilhouetteFitConfig(iterations=0))
    empty = refine_to_silhouette(anny_body, shape, noisy, transl, CAMERA,
                                 SilhouetteTargets(~mask, np.zeros_like(mask)))
    for r in (off, empty):
        assert torch.equal(r.pose, noisy) and torch.equal(r.transl, transl)


def test_what_leaves_the_frame_is_not_pulled_back_into_it(anny_body, one_thread):
    """Arms raised and the frame's top edge at the chest: what lies above the frame is unseen,
    not background. Started at the true body, the refinement keeps the arms where they are
    (measured 22 mm mean drift, hands 41 mm; when beyond the frame counted as background, the
    arms were pulled down into the image: 196 mm, hands 471 mm)."""
    import dataclasses

    camera = dataclasses.replace(CAMERA, cy=CAMERA.cy - 40.0)
    shape, pose, transl, _ = _standing(anny_body, 4, arm_style="raised", leg_style="walk",
                                       turn=0.2)
    with torch.no_grad():
        truth = anny_body(shape, pose, transl).vertices[0]
    above = project_points(truth[None], camera)[0][0][:, 1] < 0
    assert above.float().mean() > 0.3  # the arms and head are beyond the frame
    mask = _silhouette(anny_body, shape, pose, transl, camera)
    result = refine_to_silhouette(anny_body, shape, pose, transl, camera,
                                  SilhouetteTargets(~mask, mask))
    with torch.no_grad():
        moved = (anny_body(shape, result.pose, result.transl).vertices[0] - truth).norm(dim=1)
    hands = anny_body.region_mask("hands")
    assert float(moved.mean()) < 0.04 and float(moved[hands].mean()) < 0.08, (
        float(moved.mean()), float(moved[hands].mean()))


def _part_pixels(body, shape, pose, transl) -> list[tuple[np.ndarray, np.ndarray]]:
    """(pixels, vertices) of the head, the arms and hands, the legs and feet, as a CIHP
    parser labels the skin of a bare body: each pixel the part whose surface is in front."""
    groups = (("head",), ("arms", "hands"), ("legs", "feet"))
    with torch.no_grad():
        v = body(shape, pose, transl).vertices[0].numpy()
    faces = body.faces.numpy()
    masks = [body.region_mask(g).numpy() for g in groups]
    meshes = [RenderMesh(f"part{i}", v, faces[m[faces].all(1)]) for i, m in enumerate(masks)]
    rest = ~np.any([m[faces].all(1) for m in masks], axis=0)
    meshes.append(RenderMesh("rest", v, faces[rest]))
    index = render_index(meshes, CAMERA).mesh_index
    return [(index == i, m) for i, m in enumerate(masks)]


@pytest.mark.slow
def test_body_parts_pull_a_hand_held_in_front_of_the_body(anny_body, one_thread):
    """Forearms held forward, in front of the torso: an estimate with the forearms swung
    sideways projects mostly inside the silhouette, where the whole-body terms see nothing
    wrong; the arms' pixels pull the hands further back. At the true pose every part is in
    place, gated off, and the result is the one without parts."""
    from smplicit.body.joints import JOINT

    shape, pose, transl, _ = _standing(anny_body, 7, arm_style="bent", leg_style="stand",
                                       turn=0.0)
    off = pose.clone()
    for side, sign in (("left", 1.0), ("right", -1.0)):
        off[0, JOINT[f"{side}_shoulder"], 1] += sign * 0.35
    mask = _silhouette(anny_body, shape, pose, transl)
    parts = _part_pixels(anny_body, shape, pose, transl)
    hands = anny_body.region_mask("hands")

    def error(pose_, transl_) -> float:  # mean 2D error of the hands' vertices, pixels
        with torch.no_grad():
            uv = project_points(anny_body(shape, pose_, transl_).vertices[:, hands], CAMERA)[0]
            true = project_points(anny_body(shape, pose, transl).vertices[:, hands], CAMERA)[0]
        return float((uv - true).norm(dim=-1).mean())

    plain = refine_to_silhouette(anny_body, shape, off, transl, CAMERA,
                                 SilhouetteTargets(~mask, mask))
    with_parts = refine_to_silhouette(anny_body, shape, off, transl, CAMERA,
                                      SilhouetteTargets(~mask, mask, parts))
    assert with_parts.parts_refined >= 1 and plain.parts_refined == 0
    assert with_parts.parts_px[1] < with_parts.parts_px[0]
    # measured: 8.9 px at the start, 5.2 px without the parts, 4.4 px with them
    assert error(with_parts.pose, with_parts.transl) < 0.9 * error(plain.pose, plain.transl)
    at_truth = refine_to_silhouette(anny_body, shape, pose, transl, CAMERA,
                                    SilhouetteTargets(~mask, mask, parts))
    alone = refine_to_silhouette(anny_body, shape, pose, transl, CAMERA,
                                 SilhouetteTargets(~mask, mask))
    assert at_truth.parts_refined == 0
    assert torch.equal(at_truth.pose, alone.pose) and torch.equal(at_truth.transl, alone.transl)


def test_stage_checks_the_part_regions():
    from stages.body_refinement import BodyRefinementConfig

    assert BodyRefinementConfig().parts()["shoes"] == ("feet", "legs")
    with pytest.raises(ValueError, match="part_regions: unknown part 'tail'"):
        BodyRefinementConfig(part_regions={"tail": ("head",)}).parts()
    with pytest.raises(ValueError, match=r"part_regions.head: unknown body part or region 'ears'"):
        BodyRefinementConfig(part_regions={"head": ("ears",)}).parts()


def test_the_upright_prior_stands_a_body_leaning_towards_the_camera_up(anny_body, one_thread):
    """A lean towards the camera barely changes the silhouette: the refinement keeps most of
    the estimate's 6 degrees, and the upright prior stands the body up along the scene's up
    (measured: tilt 4.3 -> 0.2 degrees, mean vertex error 24.1 -> 13.5 mm)."""
    from scipy.spatial.transform import Rotation

    from smplicit.body.silhouette_fit import tilt_squared

    shape, pose, transl, _ = _standing(anny_body, 4, arm_style="down", leg_style="stand",
                                       turn=0.2)
    mask = _silhouette(anny_body, shape, pose, transl)
    lean = Rotation.from_rotvec([np.radians(6.0), 0.0, 0.0])  # about +X: towards the camera
    leaning = pose.clone()
    leaning[0, 0] = torch.from_numpy(
        (lean * Rotation.from_rotvec(pose[0, 0].double().numpy())).as_rotvec()).float()
    up = torch.tensor([0.0, 1.0, 0.0])
    with torch.no_grad():
        truth = anny_body(shape, pose, transl).vertices[0]

    def refined(weight: float):
        cfg = SilhouetteFitConfig(upright_prior=weight)
        r = refine_to_silhouette(anny_body, shape, leaning, transl, CAMERA,
                                 SilhouetteTargets(~mask, mask), cfg, up)
        with torch.no_grad():
            error = (anny_body(shape, r.pose, r.transl).vertices[0] - truth).norm(dim=1)
        return float(np.degrees(float(tilt_squared(r.pose, up)) ** 0.5)), float(error.mean())

    (tilt_off, error_off), (tilt_on, error_on) = refined(0.0), refined(50.0)
    print(f"tilt {tilt_off:.2f} -> {tilt_on:.2f} deg, error {1000 * error_off:.1f} -> "
          f"{1000 * error_on:.1f} mm")
    assert tilt_off > 3.0 and tilt_on < 1.5 and error_on < 0.8 * error_off


def test_the_scene_up_comes_from_the_frame_or_from_the_people():
    """Native bodies stand in a Y-up world; FrankMocap's live in a camera frame that may look
    down, so they get no up unless asked for the people's mean (two people or more)."""
    from stages.body_refinement import prior_up

    lean = [np.radians(10.0), 0.0, 0.0]  # leaning 10 degrees about +X
    people = [{"pose": [lean] + [[0.0] * 3] * 23}, {"pose": [[0.0, 0.4, 0.0]] + [[0.0] * 3] * 23}]
    native, frankmocap = {"source": "native", "people": people}, {"source": "frankmocap",
                                                                   "people": people}
    np.testing.assert_allclose(prior_up(native, "auto"), [0.0, 1.0, 0.0])
    assert prior_up(frankmocap, "auto") is None
    mean = prior_up(frankmocap, "people").numpy()
    np.testing.assert_allclose(np.degrees(np.arccos(mean[1])), 5.0, atol=0.01)  # half way
    assert mean[2] > 0  # +X turns +Y towards +Z
    assert prior_up({**frankmocap, "people": people[:1]}, "people") is None
    assert prior_up(native, "none") is None
    lying = [{"pose": [[np.pi / 2, 0.0, 0.0]] + [[0.0] * 3] * 23}]
    assert prior_up({"source": "native", "people": lying}, "y") is None  # no Y-up world
    with pytest.raises(ValueError, match="body_refinement.up"):
        prior_up(native, "sideways")
