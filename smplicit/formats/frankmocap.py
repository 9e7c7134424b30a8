"""FrankMocap body predictions: ``smpl_prediction/NAME_prediction_result.pkl``.

What FrankMocap's body demo saves (checked on real files): a dict with ``demo_type``,
``smpl_type`` (``'smpl'``), ``image_path``, ``body_bbox_list`` (``[x, y, w, h]`` per detection)
and ``pred_output_list``, one entry per detection, possibly ``None``. An entry holds

==================== ============== ====================================================
key                  shape          meaning
==================== ============== ====================================================
pred_body_pose       (1, 72)        SMPL axis-angle, global orientation first
pred_rotmat          (1, 24, 3, 3)  the same as rotation matrices
pred_betas           (1, 10)        SMPL shape
pred_camera          (3,)           weak perspective ``[s, tx, ty]`` on the 224-pixel crop
bbox_top_left        (2,)           crop corner in the image, pixels
bbox_scale_ratio     scalar         crop pixels per image pixel
pred_joints_img      (49, 3)        OpenPose-25 then 24 extra joints, image pixels
faces                (13776, 3)     SMPL triangles
pred_vertices_smpl   (6890, 3)      model-space vertices (x right, y down); optional
pred_vertices_img    (6890, 3)      image-space vertices, pixels; optional
==================== ============== ====================================================

Image-space vertices follow from model-space ones by ``weak_perspective_to_image``; the reader
uses it when ``pred_vertices_img`` is missing but ``pred_vertices_smpl`` is present. Pickles
are read with the restricted unpickler (``smplicit.formats.safe_pickle``): only numpy arrays and
plain containers load. This module reads and validates, and lifts image-space points to a metric
pinhole camera (``assumed_camera``, ``image_points_to_camera``); fitting a body model to them
is ``smplicit.body.registration``.
"""

from __future__ import annotations

import dataclasses
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smplicit.formats.safe_pickle import RestrictedUnpickler, UnsafePickleError

__all__ = [
    "CROP_SIZE",
    "LSP_JOINTS",
    "FrankMocapDetection",
    "FrankMocapError",
    "FrankMocapPrediction",
    "UnusableDetection",
    "assumed_camera",
    "detection_depth",
    "image_points_to_camera",
    "parse_frankmocap",
    "read_frankmocap",
    "weak_perspective_to_image",
]

CROP_SIZE = 224
"""Side of the square crop FrankMocap's body regressor sees, pixels."""
NUM_VERTICES = 6890
NUM_FACES = 13776
NUM_JOINTS_IMG = 49
LSP_JOINTS: dict[int, str] = {
    25: "right_ankle", 26: "right_knee", 27: "right_hip", 28: "left_hip", 29: "left_knee",
    30: "left_ankle", 31: "right_wrist", 32: "right_elbow", 33: "right_shoulder",
    34: "left_shoulder", 35: "left_elbow", 36: "left_wrist",
}
"""``pred_joints_img`` rows (the 24 extra joints start at 25, LSP order) -> the SMPL-layout
joint they stand for. Only limb joints: LSP's neck, head top and face points have no SMPL
kinematic joint, and the OpenPose-25 block repeats these ones with other definitions."""


class FrankMocapError(ValueError):
    """A FrankMocap prediction file is malformed; the message names file, detection and key."""


def weak_perspective_to_image(vertices: np.ndarray, pred_camera: np.ndarray,
                              top_left: np.ndarray, scale_ratio: float) -> np.ndarray:
    """FrankMocap model-space points to image pixels.

    ``((s * V + [tx, ty, 0]) * 112 + [112, 112, 0]) / scale_ratio + [top_left, 0]``
    (FrankMocap's ``convert_smpl_to_bbox`` then ``convert_bbox_to_oriIm``).

    Args:
        vertices: (N, 3) float, model space of the prediction (x right, y down in the image).
        pred_camera: (3,) weak perspective ``[s, tx, ty]`` on the 224-pixel crop.
        top_left: (2,) crop corner in the image, pixels.
        scale_ratio: crop pixels per image pixel (``bbox_scale_ratio``), > 0.

    Returns:
        (N, 3) float64: x, y in image pixels in FrankMocap's convention (no half-pixel shift
        applied), z in the same pixel scale (relative depth, no offset).
    """
    points = np.asarray(vertices, dtype=np.float64)
    camera = np.asarray(pred_camera, dtype=np.float64).reshape(-1)
    corner = np.asarray(top_left, dtype=np.float64).reshape(-1)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"vertices: expected shape (N, 3), got {points.shape}")
    if camera.shape != (3,) or corner.shape != (2,):
        raise ValueError(f"pred_camera: expected (3,), got {camera.shape}; top_left: expected "
                         f"(2,), got {corner.shape}")
    if not (math.isfinite(scale_ratio) and scale_ratio > 0):
        raise ValueError(f"scale_ratio: expected a finite number > 0, got {scale_ratio}")
    half = CROP_SIZE / 2
    scale, tx, ty = camera
    crop = (scale * points + np.array([tx, ty, 0.0])) * half + np.array([half, half, 0.0])
    return crop / scale_ratio + np.array([corner[0], corner[1], 0.0])


@dataclass(frozen=True)
class FrankMocapDetection:
    """One usable detection, validated (arrays float32 unless said otherwise)."""

    index: int
    """Position in ``pred_output_list``."""
    bbox: np.ndarray | None
    """(4,) float64 ``[x, y, w, h]`` image pixels from ``body_bbox_list``; None if absent."""
    pose: np.ndarray
    """(24, 3) SMPL axis-angle, joint 0 = global orientation (``pred_body_pose``)."""
    rotmat: np.ndarray
    """(24, 3, 3) the pose as rotation matrices."""
    betas: np.ndarray
    """(10,) SMPL shape."""
    camera: np.ndarray
    """(3,) weak perspective ``[s, tx, ty]`` on the crop."""
    bbox_top_left: np.ndarray
    """(2,) crop corner, image pixels."""
    bbox_scale_ratio: float
    """Crop pixels per image pixel."""
    joints_img: np.ndarray
    """(49, 3) joints, image pixels (OpenPose-25 then 24 extra)."""
    faces: np.ndarray | None
    """(13776, 3) int64 SMPL triangles; None if the file has none."""
    vertices_smpl: np.ndarray | None
    """(6890, 3) model-space vertices; None if absent."""
    vertices_img: np.ndarray | None
    """(6890, 3) image-space vertices, pixels; None if neither vertex array was saved."""
    vertices_img_source: str | None
    """``"file"``, ``"weak_perspective"`` (recovered from ``vertices_smpl``) or None."""


@dataclass(frozen=True)
class UnusableDetection:
    """A ``pred_output_list`` entry with nothing to fit, and why."""

    index: int
    reason: str


@dataclass(frozen=True)
class FrankMocapPrediction:
    """All detections of one image."""

    source: str
    """The file (or what the bytes were called), for messages."""
    demo_type: str
    smpl_type: str
    image_path: str
    detections: tuple[FrankMocapDetection, ...]
    """Usable detections, in file order."""
    unusable: tuple[UnusableDetection, ...]
    """Entries that are None (or empty), kept with the reason."""
    merged: tuple[UnusableDetection, ...] = ()
    """Entries that repeat an earlier detection (same crop, camera, pose and shape), merged
    into it; ``reason`` names the one kept."""
    notes: tuple[str, ...] = ()
    """What the reader tolerated (e.g. boxes it could not pair with detections)."""


def assumed_camera(image_size: tuple[int, int], focal_factor: float):
    """The pinhole camera FrankMocap's weak perspective is lifted into.

    Weak perspective has no focal length; we assume a long one, ``focal_factor`` times the
    image's longer side, principal point at the centre, camera at the world origin looking
    down +Z (OpenCV axes, as FrankMocap's model space: x right, y down). A long focal keeps
    the perspective of the lifted bodies close to FrankMocap's orthographic one.
    """
    from smplicit.geometry.camera import Camera

    width, height = (int(v) for v in image_size)
    if not (math.isfinite(focal_factor) and focal_factor > 0):
        raise ValueError(f"focal_factor: expected a finite number > 0, got {focal_factor}")
    focal = focal_factor * max(width, height)
    return Camera(fx=focal, fy=focal, cx=width / 2, cy=height / 2, width=width, height=height,
                  R=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), t=(0.0, 0.0, 0.0))


def detection_depth(scale: float, bbox_scale_ratio: float, focal: float) -> float:
    """Depth (metres) at which a pinhole camera of focal length ``focal`` (pixels) has the
    weak-perspective scale of a detection: ``s * 112 / bbox_scale_ratio = focal / Z``.

    Args:
        scale: ``pred_camera[0]``, > 0.
        bbox_scale_ratio: crop pixels per image pixel, > 0.
        focal: pixels, > 0.
    """
    if not (math.isfinite(scale) and scale > 0):
        raise FrankMocapError(f"pred_camera scale must be a number > 0, got {scale}")
    return focal * bbox_scale_ratio / (scale * CROP_SIZE / 2)


def image_points_to_camera(points_img: np.ndarray, scale: float, bbox_scale_ratio: float,
                           camera) -> np.ndarray:
    """Lift FrankMocap image-space points (vertices or joints) into ``camera``'s frame.

    The pixel-scaled relative depth z becomes metres at the detection's depth Z0
    (``Z0 * (1 + z / f)``), and each point is put on the camera ray through its pixel, so the
    lifted body projects exactly onto FrankMocap's prediction. FrankMocap's pixel coordinates
    are indices (pixel centres at integers); ours put centres at +0.5.

    Args:
        points_img: (N, 3) x, y pixels and pixel-scaled depth (``pred_vertices_img``,
            ``pred_joints_img``).
        scale: the detection's ``pred_camera[0]``.
        bbox_scale_ratio: the detection's ``bbox_scale_ratio``.
        camera: from :func:`assumed_camera` (identity extrinsics).
    Returns:
        (N, 3) float64 metres, camera frame (= world frame of ``assumed_camera``).
    """
    points = np.asarray(points_img, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points_img: expected shape (N, 3), got {points.shape}")
    depth = detection_depth(scale, bbox_scale_ratio, camera.fx) * (1.0 + points[:, 2] / camera.fx)
    u = points[:, 0] + 0.5
    v = points[:, 1] + 0.5
    return np.stack([(u - camera.cx) / camera.fx * depth, (v - camera.cy) / camera.fy * depth,
                     depth], axis=1)


# ---------------------------------------------------------------------------------------------


def _shape_text(shapes: tuple[tuple[int, ...], ...]) -> str:
    return " or ".join(str(s) for s in shapes)


def _array(entry: dict, key: str, shapes: tuple[tuple[int, ...], ...], where: str,
           dtype: Any = np.float32, required: bool = True) -> np.ndarray | None:
    """``entry[key]`` as an array of one of ``shapes``, reshaped to the last one."""
    if key not in entry or entry[key] is None:
        if required:
            raise FrankMocapError(f"{where}: missing key {key!r} (expected shape "
                                  f"{_shape_text(shapes)})")
        return None
    try:
        array = np.asarray(entry[key])
        array = array.astype(dtype)
    except (TypeError, ValueError) as exc:
        raise FrankMocapError(f"{where}: {key!r} is not numeric ({exc})") from None
    if tuple(array.shape) not in shapes:
        raise FrankMocapError(f"{where}: {key!r} has shape {tuple(array.shape)}, expected "
                              f"{_shape_text(shapes)}")
    if np.issubdtype(array.dtype, np.floating) and not np.all(np.isfinite(array)):
        raise FrankMocapError(f"{where}: {key!r} contains NaN or infinite values")
    return array.reshape(shapes[-1])


def _parse_detection(entry: dict, index: int, bbox: Any, where: str) -> FrankMocapDetection:
    at = f"{where}: detection {index}"
    ratio = _array(entry, "bbox_scale_ratio", ((1,), ()), at, np.float64)
    if not float(ratio) > 0:
        raise FrankMocapError(f"{at}: 'bbox_scale_ratio' must be > 0, got {float(ratio)}")
    box = None
    if bbox is not None:
        box = _array({"body_bbox_list": bbox}, "body_bbox_list", ((1, 4), (4,)), at, np.float64)
    camera = _array(entry, "pred_camera", ((1, 3), (3,)), at)
    top_left = _array(entry, "bbox_top_left", ((1, 2), (2,)), at)
    smpl = _array(entry, "pred_vertices_smpl", ((1, NUM_VERTICES, 3), (NUM_VERTICES, 3)), at,
                  required=False)
    img = _array(entry, "pred_vertices_img", ((1, NUM_VERTICES, 3), (NUM_VERTICES, 3)), at,
                 required=False)
    source = "file" if img is not None else None
    if img is None and smpl is not None:
        img = weak_perspective_to_image(smpl, camera, top_left, float(ratio)).astype(np.float32)
        source = "weak_perspective"
    return FrankMocapDetection(
        index=index, bbox=box,
        pose=_array(entry, "pred_body_pose", ((1, 72), (72,), (24, 3)), at),
        rotmat=_array(entry, "pred_rotmat", ((1, 24, 3, 3), (24, 3, 3)), at),
        betas=_array(entry, "pred_betas", ((1, 10), (10,)), at),
        camera=camera, bbox_top_left=top_left, bbox_scale_ratio=float(ratio),
        joints_img=_array(entry, "pred_joints_img", ((1, NUM_JOINTS_IMG, 3), (NUM_JOINTS_IMG, 3)),
                          at),
        faces=_array(entry, "faces", ((NUM_FACES, 3),), at, np.int64, required=False),
        vertices_smpl=smpl, vertices_img=img, vertices_img_source=source)


def parse_frankmocap(data: Any, source: str = "<FrankMocap prediction>") -> FrankMocapPrediction:
    """Validate an unpickled FrankMocap prediction dict (or unpickle ``bytes`` first).

    Raises:
        UnsafePickleError: the pickle asks for classes other than numpy arrays / containers.
        FrankMocapError: not a pickle, missing keys, wrong shapes, non-finite values; the
            message names ``source``, the detection index, the key, expected and actual shape.
    """
    if isinstance(data, bytes | bytearray | memoryview):
        try:
            data = RestrictedUnpickler(io.BytesIO(bytes(data)), source).load()
        except UnsafePickleError:
            raise
        except Exception as exc:  # truncated, or not a pickle at all
            raise FrankMocapError(f"{source}: not a readable pickle file ({exc})") from exc
    if not isinstance(data, dict):
        raise FrankMocapError(f"{source}: expected a dict, got {type(data).__name__}")
    if "pred_output_list" not in data:
        raise FrankMocapError(f"{source}: missing key 'pred_output_list'; keys: {sorted(data)}")
    smpl_type = str(data.get("smpl_type", "smpl"))
    if smpl_type != "smpl":
        raise FrankMocapError(f"{source}: smpl_type {smpl_type!r} is not supported (only "
                              "'smpl': run FrankMocap's body demo without --use_smplx)")
    demo_type = str(data.get("demo_type", "body"))
    if demo_type == "hand":
        raise FrankMocapError(f"{source}: demo_type 'hand' holds no body predictions")
    outputs = data["pred_output_list"]
    if not isinstance(outputs, list | tuple):
        raise FrankMocapError(f"{source}: 'pred_output_list' must be a list, "
                              f"got {type(outputs).__name__}")
    bboxes = data.get("body_bbox_list")
    detections, unusable, merged, notes = [], [], [], []
    for index, entry in enumerate(outputs):
        if entry is None or (isinstance(entry, dict) and not entry):
            unusable.append(UnusableDetection(index, "FrankMocap gave no prediction for this "
                                                     "detection (entry is empty)"))
            continue
        if not isinstance(entry, dict):
            raise FrankMocapError(f"{source}: detection {index}: expected a dict or None, got "
                                  f"{type(entry).__name__}")
        detections.append(_parse_detection(entry, index, None, source))
    detections, merged = _merge_repeats(detections)
    # FrankMocap's body demo can list each detection twice (the second time without vertex
    # arrays) while body_bbox_list has one box per detection: pair the boxes with what is left.
    if bboxes is not None:
        if len(bboxes) == len(outputs):
            by_index = dict(enumerate(bboxes))
            boxes = [by_index[d.index] for d in detections]
        elif len(bboxes) == len(detections) and not unusable:
            boxes = list(bboxes)
        else:
            boxes = [None] * len(detections)
            notes.append(f"'body_bbox_list' has {len(bboxes)} boxes for {len(outputs)} entries "
                         f"({len(detections)} distinct detections): boxes not used")
        detections = [dataclasses.replace(d, bbox=None if b is None else _array(
            {"body_bbox_list": b}, "body_bbox_list", ((1, 4), (4,)),
            f"{source}: detection {d.index}", np.float64)) for d, b in zip(detections, boxes,
                                                                          strict=True)]
    return FrankMocapPrediction(source=source, demo_type=demo_type, smpl_type=smpl_type,
                                image_path=str(data.get("image_path", "")),
                                detections=tuple(detections), unusable=tuple(unusable),
                                merged=tuple(merged), notes=tuple(notes))


def _same_detection(a: FrankMocapDetection, b: FrankMocapDetection) -> bool:
    """Same crop, camera, pose and shape, and vertex arrays that do not differ (the body
    demo's repeats carry none)."""
    for x, y in ((a.vertices_img, b.vertices_img), (a.vertices_smpl, b.vertices_smpl)):
        if x is not None and y is not None and not np.array_equal(x, y):
            return False
    return (np.array_equal(a.bbox_top_left, b.bbox_top_left)
            and a.bbox_scale_ratio == b.bbox_scale_ratio
            and np.array_equal(a.camera, b.camera) and np.array_equal(a.pose, b.pose)
            and np.array_equal(a.betas, b.betas))


def _merge_repeats(detections: list[FrankMocapDetection],
                   ) -> tuple[list[FrankMocapDetection], list[UnusableDetection]]:
    """Detections without repeats, and the repeats merged away. Of a detection and its
    repeats, the first one with vertex arrays is kept (else the first)."""
    kept: list[FrankMocapDetection] = []
    merged: list[UnusableDetection] = []
    for d in detections:
        twin = next((k for k, e in enumerate(kept) if _same_detection(e, d)), None)
        if twin is None:
            kept.append(d)
            continue
        first = kept[twin]
        if first.vertices_img is None and d.vertices_img is not None:
            kept[twin], d, first = d, first, d
        merged.append(UnusableDetection(d.index, f"repeats detection {first.index} (same crop, "
                                                 "camera, pose and shape): merged into it"))
    return sorted(kept, key=lambda e: e.index), merged


def read_frankmocap(path: str | Path) -> FrankMocapPrediction:
    """Read and validate ``NAME_prediction_result.pkl`` (restricted unpickler)."""
    path = Path(path)
    return parse_frankmocap(path.read_bytes(), str(path))
