"""FrankMocap predictions to metric bodies: lifting, Anny registration, SMPL as is, the stage,
and the original SMPLicit layout end to end with 18 detections in one image."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch
from conftest import FAST

from smplicit.body.joints import JOINT
from smplicit.formats.frankmocap import (
    assumed_camera,
    image_points_to_camera,
    weak_perspective_to_image,
)
from smplicit.geometry.camera import Camera, project_points
from smplicit.synth.original_layout import camera_frame_body, frankmocap_entry
from smplicit.synth.poses import sample_pose
from stages import body_input, body_registration

CAMERA = Camera.look_at(np.array([0.2, 1.2, 3.5]), (0.0, 0.9, 0.0), fov_y_deg=45.0,
                        width=640, height=480)


def _known_body(body, seed):
    rng = np.random.default_rng(seed)
    shape = torch.tensor([[0.3, 0.6, 0.7, 0.4, 0.7, 0.5]]) if body.name == "anny" else \
        torch.from_numpy(rng.normal(0, 0.5, (1, body.num_shape_params))).float()
    pose = sample_pose(rng)
    with torch.no_grad():
        lowest = float(body(shape, pose).vertices[0, :, 1].min())
    transl = torch.tensor([[0.1, -lowest, 0.0]])
    return shape, pose, transl, rng


def _prediction_pickle(entries, boxes) -> bytes:
    return pickle.dumps({"demo_type": "body", "smpl_type": "smpl", "image_path": "x.jpg",
                         "body_bbox_list": boxes, "pred_output_list": entries})


def _stage(data: bytes, **cfg):
    image = np.zeros((CAMERA.height, CAMERA.width, 3), np.uint8)
    read = body_input.run({"body_estimates": data, "image": image}, body_input.BodyInputConfig())
    config = body_registration.BodyRegistrationConfig(**cfg)
    return body_registration.run(read, config)["estimated_bodies"], config


def _lift_known(verts, joints, entry, camera):
    """The known body through the file's projection and the stage's lift."""
    s, ratio = float(entry["pred_camera"][0]), float(entry["bbox_scale_ratio"])
    pelvis = joints[JOINT["pelvis"]]
    out = []
    for points in (verts, joints):
        img = weak_perspective_to_image(points - pelvis, entry["pred_camera"],
                                        entry["bbox_top_left"], ratio)
        out.append(image_points_to_camera(img, s, ratio, camera))
    return out


def test_lifted_points_project_onto_the_prediction():
    entry_points = np.array([[100.0, 50.0, 0.0], [300.0, 400.0, -20.0], [639.0, 0.0, 35.0]])
    camera = assumed_camera((640, 480), 10.0)
    lifted = image_points_to_camera(entry_points, 0.9, 0.5, camera)
    uv, depth = project_points(torch.from_numpy(lifted)[None].float(), camera)
    assert np.abs(uv[0].numpy() - 0.5 - entry_points[:, :2]).max() < 1e-3
    # Depth: the detection's depth plus the relative depth at the weak-perspective scale.
    z0 = camera.fx * 0.5 / (0.9 * 112)
    assert np.allclose(depth[0].numpy(), z0 * (1 + entry_points[:, 2] / camera.fx), rtol=1e-5)
    with pytest.raises(ValueError, match="scale must be"):
        image_points_to_camera(entry_points, 0.0, 0.5, camera)


@pytest.mark.parametrize("with_vertices", [True, False])
def test_anny_registration_recovers_a_known_body(anny_body, one_thread, with_vertices):
    """The registration goal: a FrankMocap-format pickle made from a known Anny body (weak
    perspective, FrankMocap's pose with 5 degrees of noise per joint, zero betas) ->
    mean vertex distance <= 15 mm and joints <= 20 mm (joints alone: joints <= 20 mm)."""
    shape, pose, transl, rng = _known_body(anny_body, 1)
    verts, joints, pose_cam = camera_frame_body(anny_body, shape[0], pose[0], transl[0], CAMERA)
    noisy = pose_cam + rng.normal(0, np.radians(5), pose_cam.shape)
    entry, bbox = frankmocap_entry(verts, joints, noisy, CAMERA, projection="weak",
                                   with_vertices=with_vertices)
    bodies, _ = _stage(_prediction_pickle([entry], [bbox]))
    assert bodies["registration_required"] is False and bodies["dropped"] == []
    [person] = bodies["people"]
    camera = Camera.from_dict(bodies["camera"])
    known_v, known_j = _lift_known(verts, joints, entry, camera)
    with torch.no_grad():
        fitted = anny_body(torch.tensor([person["shape"]]), torch.tensor([person["pose"]]),
                           torch.tensor([person["transl"]]))
    vertex_mm = np.linalg.norm(fitted.vertices[0].numpy() - known_v, axis=1).mean() * 1000
    joint_mm = np.linalg.norm(fitted.joints[0].numpy() - known_j, axis=1).mean() * 1000
    # Measured (benchmarks/bench_registration.py, 4 trials): 6.0 mm / 4.7 mm with vertices;
    # joints alone 20.7 mm / 9.5 mm.
    assert joint_mm <= 20.0, joint_mm
    registration = person["registration"]
    if with_vertices:
        assert vertex_mm <= 15.0, vertex_mm
        assert registration["surface_residual_mm"] < 10.0
    else:
        assert registration["surface_residual_mm"] is None
        assert "joints alone" in registration["method"]
    assert registration["joint_residual_mm"] < 20.0


def test_a_persons_registration_does_not_depend_on_who_else_is_registered(anny_body, one_thread):
    """Registered beside another person or alone, a body comes out the same (the screen
    changes who is registered with whom)."""
    from smplicit.body.registration import RegistrationConfig, RegistrationTarget, register_bodies

    targets = []
    for seed in (1, 2):
        shape, pose, transl, rng = _known_body(anny_body, seed)
        with torch.no_grad():
            out = anny_body(shape, pose, transl)
        noisy = pose[0].numpy() + rng.normal(0, np.radians(5), (24, 3))
        targets.append(RegistrationTarget(joints=out.joints[0].numpy()[:14],
                                          joint_index=np.arange(14), init_pose=noisy,
                                          vertices=out.vertices[0].numpy()))
    cfg = RegistrationConfig(iterations=12, rigid_iterations=4)
    both = register_bodies(anny_body, targets, cfg)
    alone = register_bodies(anny_body, targets[1:], cfg)
    assert np.abs(np.asarray(both[1].pose) - np.asarray(alone[0].pose)).max() < 2e-3  # float32
    assert np.abs(np.asarray(both[1].shape) - np.asarray(alone[0].shape)).max() < 2e-3
    assert np.abs(np.asarray(both[1].pose) - targets[1].init_pose).max() > 1e-3  # it moved


def test_failed_registration_drops_the_person_with_a_reason(anny_body, one_thread):
    shape, pose, transl, rng = _known_body(anny_body, 2)
    verts, joints, pose_cam = camera_frame_body(anny_body, shape[0], pose[0], transl[0], CAMERA)
    good, box = frankmocap_entry(verts, joints, pose_cam, CAMERA)
    bad = dict(good)  # a mis-detection: its "surface" is noise spread over the image
    bad["pred_vertices_img"] = np.column_stack([
        rng.uniform(0, 640, 6890), rng.uniform(0, 480, 6890), rng.uniform(-50, 50, 6890)
    ]).astype(np.float32)
    bodies, _ = _stage(_prediction_pickle([good, bad, None], [box, box, np.zeros(4)]),
                       fit=body_registration.RegistrationConfig(iterations=40))
    assert [p["id"] for p in bodies["people"]] == [1]
    [dropped] = bodies["dropped"]
    assert dropped["id"] == 2 and "surface residual" in dropped["reason"]
    assert [u["detection_index"] for u in bodies["unusable_detections"]] == [2]


def test_a_detection_over_no_labels_is_left_out_before_registration(anny_body, one_thread):
    """A spectator the parse did not label is not registered (it would cost a fit); the
    labelled person next to it is."""
    from smplicit.formats.label_maps import garment_masks, load_scheme

    shape, pose, transl, _ = _known_body(anny_body, 3)
    entries, boxes = [], []
    for dx in (-0.6, 0.6):
        verts, joints, pose_cam = camera_frame_body(
            anny_body, shape[0], pose[0], transl[0] + torch.tensor([dx, 0.0, 0.0]), CAMERA)
        entry, box = frankmocap_entry(verts, joints, pose_cam, CAMERA)
        entries.append(entry)
        boxes.append(box)
    image = np.zeros((CAMERA.height, CAMERA.width, 3), np.uint8)
    read = body_input.run({"body_estimates": _prediction_pickle(entries, boxes),
                           "image": image}, body_input.BodyInputConfig())
    labels = np.zeros((CAMERA.height, CAMERA.width), np.uint8)
    u = entries[0]["pred_vertices_img"][:, 0]
    labels[:, int(u.min()):int(u.max()) + 1] = 5  # "upper clothes" over the first person only
    masks = garment_masks(labels, load_scheme("cihp"), 0).to_npz()
    config = body_registration.BodyRegistrationConfig(
        fit=body_registration.RegistrationConfig(iterations=10))
    bodies = body_registration.run({**read, "garment_masks": masks}, config)["estimated_bodies"]
    assert [p["id"] for p in bodies["people"]] == [1]
    [dropped] = bodies["dropped"]
    assert dropped["id"] == 2 and dropped["reason"].startswith("no labelled pixels under it")
    assert "not registered" in dropped["reason"] and "registration" not in dropped


def _scene_entries(anny_body, offsets):
    """FrankMocap entries (and boxes) of one known body placed at each camera-frame offset,
    with each body's own silhouette (exact index pass of its mesh, alone)."""
    from smplicit.render.render import render_index
    from smplicit.render.scene import RenderMesh

    shape, pose, transl, _ = _known_body(anny_body, 3)
    at_origin = Camera(fx=CAMERA.fx, fy=CAMERA.fy, cx=CAMERA.cx, cy=CAMERA.cy,
                       width=CAMERA.width, height=CAMERA.height,
                       R=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), t=(0, 0, 0))
    entries, boxes, meshes = [], [], []
    for offset in offsets:
        verts, joints, pose_cam = camera_frame_body(anny_body, shape[0], pose[0], transl[0],
                                                    CAMERA)
        verts, joints = verts + offset, joints + offset
        entry, box = frankmocap_entry(verts, joints, pose_cam, CAMERA)
        entries.append(entry)
        boxes.append(box)
        meshes.append(RenderMesh(f"b{len(meshes)}", verts, anny_body.faces.numpy()))
    index = render_index(meshes, at_origin).mesh_index
    return entries, boxes, index


def _screened(entries, boxes, labels, instance_map):
    from smplicit.formats.label_maps import garment_masks, load_scheme

    image = np.zeros((CAMERA.height, CAMERA.width, 3), np.uint8)
    read = body_input.run({"body_estimates": _prediction_pickle(entries, boxes),
                           "image": image}, body_input.BodyInputConfig())
    masks = garment_masks(labels, load_scheme("cihp"), 0).to_npz()
    instances = {"present": np.array(instance_map is not None),
                 "instance_map": (np.zeros(labels.shape, np.int32) if instance_map is None
                                  else instance_map),
                 "ids": np.unique(instance_map[instance_map > 0]) if instance_map is not None
                 else np.zeros(0, np.int32)}
    config = body_registration.BodyRegistrationConfig(  # the screen judged, not the fit
        fit=body_registration.RegistrationConfig(iterations=5), max_surface_residual_mm=1e3,
        max_joint_residual_mm=1e3)
    bodies = body_registration.run({**read, "garment_masks": masks, "instances": instances},
                                   config)["estimated_bodies"]
    return [p["id"] for p in bodies["people"]], {d["id"]: d["reason"] for d in bodies["dropped"]}


def test_a_spectator_behind_a_labelled_person_is_left_out_before_registration(
        anny_body, one_thread):
    """A spectator 2 m behind a labelled person, a little to the side, has many of its image
    points on that person's labels; the screen (person_masks' rules on the splatted image
    vertices) still leaves it out unregistered, with or without the instance map. Two
    labelled people the parser merged into one instance are both registered."""
    entries, boxes, index = _scene_entries(
        anny_body, [np.zeros(3), np.array([0.35, 0.0, 2.0])])
    labels = np.where(index == 0, 5, 0).astype(np.uint8)  # the front person's "upper clothes"
    points = entries[1]["pred_vertices_img"]
    share = body_registration.labelled_fraction(points, labels > 0, (CAMERA.width, CAMERA.height))
    assert share > 0.1  # the old screen, points on labels, would have registered it
    for instance_map in ((labels > 0).astype(np.int32), None):
        kept, dropped = _screened(entries, boxes, labels, instance_map)
        assert kept == [1], (instance_map is None, dropped)
        assert dropped[2].endswith("; judged on its image vertices: not registered"), dropped

    entries, boxes, index = _scene_entries(anny_body, [np.zeros(3), np.array([0.45, 0, 0.1])])
    labels = np.where(index >= 0, 5, 0).astype(np.uint8)
    kept, dropped = _screened(entries, boxes, labels, (labels > 0).astype(np.int32))
    assert kept == [1, 2] and not dropped


def test_smpl_model_uses_frankmocap_parameters(synthetic_smpl_path):
    from smplicit.body import BodyConfig, build_body_model

    cfg = BodyConfig(model="smpl", smpl_path=str(synthetic_smpl_path))
    smpl = build_body_model(cfg)
    shape, pose, transl, _ = _known_body(smpl, 3)
    verts, joints, pose_cam = camera_frame_body(smpl, shape[0], pose[0], transl[0], CAMERA)
    entry, box = frankmocap_entry(verts, joints, pose_cam, CAMERA, projection="weak")
    entry["pred_betas"] = shape.numpy()
    bodies, _ = _stage(_prediction_pickle([entry], [box]), body=cfg)
    [person] = bodies["people"]
    assert person["body_model"] == "smpl"
    assert np.allclose(person["shape"], shape[0].numpy(), atol=1e-6)
    assert np.allclose(person["pose"], pose_cam, atol=1e-5)
    # With the exact SMPL, only the lift's perspective is left: millimetres at 10x focal.
    assert person["registration"]["surface_residual_mm"] < 5.0
    camera = Camera.from_dict(bodies["camera"])
    known_v, _ = _lift_known(verts, joints, entry, camera)
    with torch.no_grad():
        posed = smpl(shape, torch.tensor([person["pose"]]).float(),
                     torch.tensor([person["transl"]]).float())
    assert np.linalg.norm(posed.vertices[0].numpy() - known_v, axis=1).mean() < 0.005


def test_native_estimates_pass_through(tmp_path):
    data = {"format": "smplicit-body-estimates/1", "image": "a.png", "image_size": [640, 480],
            "camera": CAMERA.to_dict(),
            "people": [{"id": 1, "body_model": "anny", "shape": [0.5] * 6,
                        "pose": [[0.0] * 3] * 24, "transl": [0.0, 0.0, 0.0]}]}
    bodies, _ = _stage(json.dumps(data).encode())
    assert bodies["source"] == "native" and bodies["camera"] == CAMERA.to_dict()
    assert bodies["people"][0]["shape"] == [0.5] * 6


@pytest.mark.slow
def test_original_layout_with_18_detections_runs_end_to_end(anny_body, tmp_path):
    """A crowd photo in the original SMPLicit layout (FrankMocap pickle, palette label map,
    instance map): 4 labelled people, 12 unlabelled spectators, one empty FrankMocap entry
    and one mis-detection (a cloud of points over a labelled person). Only the labelled
    people are fitted; each other detection is left out with its reason."""
    import run_pipeline
    from smplicit.synth.original_layout import write_original_layout
    from smplicit.synth.scenes import SceneConfig, generate_scene, write_scene

    native, original = tmp_path / "native", tmp_path / "original"
    cfg = SceneConfig(width=640, height=200, min_people=4, max_people=4, max_garments=1,
                      spp=1, coat_probability=0.0, spectators=12)
    write_scene(generate_scene("crowd", 5, cfg, anny_body), native, gt_meshes=False)
    write_original_layout(native, original, anny_body, empty_entries=1)
    pkl = original / "smpl_prediction" / "crowd_prediction_result.pkl"
    prediction = pickle.loads(pkl.read_bytes())
    bad = dict(prediction["pred_output_list"][0])
    x, y, w, h = prediction["body_bbox_list"][0]  # a cloud over a labelled person's box
    bad["pred_vertices_img"] = np.random.default_rng(0).uniform(
        (x, y, 0), (x + w, y + h, 50), (6890, 3)).astype(np.float32)
    prediction["pred_output_list"].append(bad)
    prediction["body_bbox_list"].append(prediction["body_bbox_list"][0])
    pkl.write_bytes(pickle.dumps(prediction))
    assert len(prediction["pred_output_list"]) == 18

    out = tmp_path / "out"
    code = run_pipeline.main(["--images", str(original / "images"), "--out", str(out),
                              "--no-progress", *FAST, "body_registration.fit.iterations=60"])
    assert code == 0
    bodies = json.loads((out / "crowd/body_registration/estimated_bodies.json").read_text())
    registered = {p["detection_index"] for p in bodies["people"]}
    assert {0, 1, 2, 3} <= registered and 17 not in registered
    summary = json.loads((out / "summary.json").read_text())
    left = {p["detection_index"]: p["reason"].split(":")[0] for p in summary["people_left_out"]}
    assert left.pop(16) == "FrankMocap gave no prediction for this detection (entry is empty)"
    # the cloud lost the labelled person's instance to detection 0: left out unregistered
    assert left.pop(17) == "no labelled pixels under it; judged on its image vertices"
    assert sorted(left) == list(range(4, 16))  # the spectators, with the reason of each
    assert all(r.startswith("no labelled pixels under it") for r in left.values()), left
    assert summary["num_images_checked"] == 1 and summary["num_garments"] >= 3
