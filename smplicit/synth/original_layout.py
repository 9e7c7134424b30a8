"""Turn synthetic scenes (native layout) into the original SMPLicit layout, FrankMocap style.

Writes, for every image of a native folder::

    OUT/images/NAME.png
    OUT/smpl_prediction/NAME_prediction_result.pkl   # FrankMocap body-demo format
    OUT/cloth_segmentation/NAME.png                  # palette PNG of CIHP indices
    OUT/instance_segmentation/NAME.png               # person ids (8-bit)

The "prediction" of a person is its native body estimate seen as FrankMocap would report it:
the camera-frame pose (global orientation first), image-space vertices and joints, a
weak-perspective camera on a 224-pixel crop around the person. The body is Anny, not SMPL,
so ``pred_vertices_smpl`` holds a fixed subset of 6890 of Anny's vertices (a surface sample:
the registration is correspondence-free), ``pred_betas`` are zeros and the 49 joints are
Anny's SMPL-layout joints under their OpenPose / LSP names. By default the image-space
vertices are the exact perspective projection (what FrankMocap's 2D alignment aims for);
``projection="weak"`` uses FrankMocap's own weak-perspective formula instead.

CLI: ``python -m smplicit.synth.original_layout --scenes examples/demo --out DIR
[--empty-entries N] [--repeats] [--jpeg-quality Q]`` (N extra ``None`` detections per image,
as FrankMocap writes for people it detected but could not fit; every detection listed twice,
as its body demo does; JPEG images).
"""

from __future__ import annotations

import argparse
import io
import json
import pickle
from pathlib import Path

import numpy as np
import torch

from smplicit.body import BodyModel, build_body_model
from smplicit.body.joints import JOINT
from smplicit.body.lbs import axis_angle_to_matrix
from smplicit.formats.frankmocap import (
    CROP_SIZE,
    NUM_JOINTS_IMG,
    NUM_VERTICES,
    weak_perspective_to_image,
)
from smplicit.geometry.camera import Camera, project_points

__all__ = ["JOINTS_49", "frankmocap_entry", "frankmocap_prediction", "main",
           "write_original_layout"]

# The SMPL-layout joint standing in for each of FrankMocap's 49 image joints (OpenPose-25,
# then SPIN's 24 extra: LSP 14, MPII pelvis and thorax, H36M spine, jaw, head, face points).
JOINTS_49: tuple[str, ...] = (
    "head", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder",
    "left_elbow", "left_wrist", "pelvis", "right_hip", "right_knee", "right_ankle", "left_hip",
    "left_knee", "left_ankle", "head", "head", "head", "head", "left_foot", "left_foot",
    "left_ankle", "right_foot", "right_foot", "right_ankle",
    "right_ankle", "right_knee", "right_hip", "left_hip", "left_knee", "left_ankle",
    "right_wrist", "right_elbow", "right_shoulder", "left_shoulder", "left_elbow",
    "left_wrist", "neck", "head", "pelvis", "spine3", "spine1", "head", "head", "head", "head",
    "head", "head", "head",
)  # fmt: skip
assert len(JOINTS_49) == NUM_JOINTS_IMG


def _matrix_to_axis_angle(rot: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(rot).as_rotvec()


def vertex_subset(num_vertices: int, seed: int = 0) -> np.ndarray:
    """A fixed sorted subset of ``NUM_VERTICES`` body vertex indices (all if fewer)."""
    rng = np.random.default_rng(seed)
    if num_vertices <= NUM_VERTICES:
        return np.arange(num_vertices)
    return np.sort(rng.choice(num_vertices, NUM_VERTICES, replace=False))


def frankmocap_entry(vertices_cam: np.ndarray, joints_cam: np.ndarray, pose_cam: np.ndarray,
                     camera: Camera, projection: str = "perspective",
                     with_vertices: bool = True) -> tuple[dict, list[float]]:
    """One ``pred_output_list`` entry for a body given in the camera frame.

    Args:
        vertices_cam: (V, 3) the body's vertices, camera frame (OpenCV), metres.
        joints_cam: (24, 3) its SMPL-layout joints, camera frame.
        pose_cam: (24, 3) its pose with the camera-frame global orientation first.
        camera: intrinsics of the image (extrinsics unused: points are in the camera frame).
        projection: ``"perspective"`` (image points = exact projection) or ``"weak"``
            (FrankMocap's weak-perspective formula on the pelvis-centred model space).
        with_vertices: False drops both vertex arrays (FrankMocap sometimes omits them).
    Returns:
        (entry, bbox [x, y, w, h]).
    """
    verts = np.asarray(vertices_cam, np.float64)
    joints = np.asarray(joints_cam, np.float64)
    pelvis = joints[JOINT["pelvis"]]
    f = camera.fx

    camera_at_origin = Camera(fx=camera.fx, fy=camera.fy, cx=camera.cx, cy=camera.cy,
                              width=camera.width, height=camera.height,
                              R=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
                              t=(0.0, 0.0, 0.0))

    def perspective(points):
        """FrankMocap image space: pixel indices (centres at integers), z in pixels."""
        uv, _ = project_points(torch.from_numpy(points)[None].float(), camera_at_origin)
        z = (points[:, 2] - pelvis[2]) * f / pelvis[2]
        return np.concatenate([uv[0].double().numpy() - 0.5, z[:, None]], 1)

    img = perspective(verts)
    lo, hi = img[:, :2].min(0), img[:, :2].max(0)
    bbox = [float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1])]
    size = 1.2 * max(hi - lo)
    ratio = CROP_SIZE / size  # crop pixels per image pixel
    top_left = (lo + hi) / 2 - size / 2
    # Weak perspective at the pelvis depth: pixels per metre f / Z = s * 112 / ratio.
    half = CROP_SIZE / 2
    scale = f * ratio / (half * pelvis[2])
    pelvis_px = perspective(pelvis[None])[0, :2]
    tx, ty = ((pelvis_px - top_left) * ratio - half) / half
    model = verts - pelvis  # pelvis-centred model space, metres (x right, y down)
    model_joints = joints - pelvis
    wp = (lambda p: weak_perspective_to_image(p, np.array([scale, tx, ty]), top_left, ratio))
    if projection == "weak":
        img, joints_img = wp(model), wp(model_joints)
    elif projection == "perspective":
        joints_img = perspective(joints)
    else:
        raise ValueError(f"projection must be 'perspective' or 'weak', got {projection!r}")
    pose = np.asarray(pose_cam, np.float64).reshape(24, 3)
    entry = {
        "pred_body_pose": pose.reshape(1, 72).astype(np.float32),
        "pred_rotmat": axis_angle_to_matrix(torch.from_numpy(pose).float()).numpy()[None],
        "pred_betas": np.zeros((1, 10), np.float32),
        "pred_camera": np.array([scale, tx, ty], np.float32),
        "bbox_top_left": top_left.astype(np.float32),
        "bbox_scale_ratio": np.float64(ratio),
        "pred_joints_img": joints_img[[JOINT[n] for n in JOINTS_49]].astype(np.float32),
    }
    if with_vertices:
        pick = vertex_subset(len(verts))
        entry["pred_vertices_smpl"] = model[pick].astype(np.float32)
        entry["pred_vertices_img"] = img[pick].astype(np.float32)
    return entry, bbox


def camera_frame_body(body: BodyModel, shape, pose, transl, camera: Camera):
    """A body given in the world frame, expressed in the camera frame.

    Returns (vertices (V, 3), joints (24, 3), pose_cam (24, 3)) as numpy: the global
    orientation becomes ``R_cam @ R_global``; the rest of the pose is unchanged.
    """
    with torch.no_grad():
        out = body(torch.as_tensor(shape).float().reshape(1, -1),
                   torch.as_tensor(pose).float().reshape(1, 24, 3),
                   torch.as_tensor(transl).float().reshape(1, 3))
    R, t = camera.R_array, camera.t_array
    verts = out.vertices[0].double().numpy() @ R.T + t
    joints = out.joints[0].double().numpy() @ R.T + t
    pose_cam = np.asarray(pose, np.float64).reshape(24, 3).copy()
    global_rot = axis_angle_to_matrix(torch.from_numpy(pose_cam[0]).float()).double().numpy()
    pose_cam[0] = _matrix_to_axis_angle(R @ global_rot)
    return verts, joints, pose_cam


def frankmocap_prediction(estimates: dict, body: BodyModel, image_path: str,
                          empty_entries: int = 0, projection: str = "perspective",
                          repeats: bool = False) -> dict:
    """A FrankMocap prediction dict for one native ``body_estimates`` dict.

    ``empty_entries`` ``None`` detections are appended (people FrankMocap could not fit).
    ``repeats``: as the body demo writes them, ``pred_output_list`` then lists every
    detection a second time without vertex arrays (2N entries for N boxes), and
    ``hand_bbox_list`` holds N ``None``.
    """
    camera = Camera.from_dict(estimates["camera"])
    outputs, boxes = [], []
    for person in estimates["people"]:
        verts, joints, pose_cam = camera_frame_body(body, person["shape"], person["pose"],
                                                    person["transl"], camera)
        entry, bbox = frankmocap_entry(verts, joints, pose_cam, camera, projection)
        outputs.append(entry)
        boxes.append(np.array(bbox, np.float32))
    for _ in range(empty_entries):
        outputs.append(None)
        boxes.append(np.zeros(4, np.float32))
    prediction = {"demo_type": "body", "smpl_type": "smpl", "image_path": image_path,
                  "body_bbox_list": boxes, "pred_output_list": outputs}
    if repeats:
        outputs += [None if e is None else {k: v for k, v in e.items()
                                            if k not in ("pred_vertices_smpl",
                                                         "pred_vertices_img")}
                    for e in list(outputs)]
        prediction["hand_bbox_list"] = [None] * len(boxes)
    return prediction


def write_original_layout(scenes: Path, out: Path, body: BodyModel | None = None,
                          empty_entries: int = 0, projection: str = "perspective",
                          repeats: bool = False, jpeg_quality: int = 0) -> list[str]:
    """Convert every image of a native folder; returns the image names written.

    ``repeats``: FrankMocap's repeated entries (``frankmocap_prediction``); ``jpeg_quality``
    > 0 writes the images as JPEG of that quality (as photos come), else as they are.
    """
    from PIL import Image

    from smplicit.formats.fileio import atomic_write_bytes
    from smplicit.formats.label_maps import load_scheme

    body = body or build_body_model()
    palette = load_scheme("cihp").palette or {}
    flat = [0] * 768
    for index, rgb in palette.items():
        flat[3 * index: 3 * index + 3] = list(rgb)
    names = []
    for est_path in sorted((scenes / "body_estimates").glob("*.json")):
        estimates = json.loads(est_path.read_text())
        name = Path(estimates["image"]).stem
        image = scenes / "images" / estimates["image"]
        target = image.name
        if jpeg_quality > 0:
            target = f"{name}.jpg"
            buffer = io.BytesIO()
            Image.open(image).convert("RGB").save(buffer, format="JPEG", quality=jpeg_quality)
            atomic_write_bytes(out / "images" / target, buffer.getvalue())
        else:
            atomic_write_bytes(out / "images" / target, image.read_bytes())
        prediction = frankmocap_prediction(estimates, body, f"./images/{target}",
                                           empty_entries, projection, repeats)
        atomic_write_bytes(out / "smpl_prediction" / f"{name}_prediction_result.pkl",
                           pickle.dumps(prediction, protocol=4))
        labels = Image.open(scenes / "cloth_segmentation" / f"{name}.png")
        indexed = Image.fromarray(np.asarray(labels, np.uint8), mode="P")
        indexed.putpalette(flat)
        buffer = io.BytesIO()
        indexed.save(buffer, format="PNG")
        atomic_write_bytes(out / "cloth_segmentation" / f"{name}.png", buffer.getvalue())
        instances = scenes / "instance_segmentation" / f"{name}.png"
        atomic_write_bytes(out / "instance_segmentation" / f"{name}.png", instances.read_bytes())
        names.append(name)
    return names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=Path, required=True, help="a native-layout folder")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--empty-entries", type=int, default=0,
                    help="None detections appended to every prediction")
    ap.add_argument("--projection", choices=("perspective", "weak"), default="perspective")
    ap.add_argument("--repeats", action="store_true",
                    help="list every detection twice, the second without vertices (body demo)")
    ap.add_argument("--jpeg-quality", type=int, default=0, help="> 0: write JPEG images")
    args = ap.parse_args(argv)
    names = write_original_layout(args.scenes, args.out, empty_entries=args.empty_entries,
                                  projection=args.projection, repeats=args.repeats,
                                  jpeg_quality=args.jpeg_quality)
    print(f"wrote {len(names)} images in the original layout -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
