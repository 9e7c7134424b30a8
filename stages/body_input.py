"""Stage ``body_input``: read and validate one image's body estimates.

Reads either the native JSON (``smplicit.formats.body_estimates``: a full camera and per-person
SMPL-layout parameters in metres) or a FrankMocap ``*_prediction_result.pkl``
(``smplicit.formats.frankmocap``: weak-perspective crops, no metric camera). For FrankMocap the
validated detections are passed on with ``registration_required: true``; the next stage,
``body_registration``, turns them into metric bodies.

Outputs:
- ``body_predictions`` (json, format ``smplicit-bodies/1``): ``source`` (``native`` | ``frankmocap``),
  ``image``, ``image_size`` [W, H] of the actual image, ``camera`` (native) or null,
  ``registration_required``, ``people`` (kept persons), ``dropped`` (persons under
  ``min_score``, with their score), ``unusable_detections`` (FrankMocap entries that were
  None), ``merged_detections`` (FrankMocap entries repeating an earlier detection, as its
  body demo writes them: merged into it, each with the one kept) and ``notes`` (what else was
  tolerated). A native person is the file's entry; a FrankMocap person has ``id`` (detection index
  + 1; not yet matched to instance-map ids), ``detection_index``, ``body_model`` "smpl",
  ``shape`` (10 betas), ``pose`` (24 x 3 axis-angle), ``transl`` null, ``bbox``, ``score`` null,
  ``weak_perspective`` {s, tx, ty, bbox_top_left, bbox_scale_ratio, crop_size},
  ``joints_img`` (49 x 3 pixels) and ``vertices_img_source``.
- ``image_vertices`` (npz): ``ids`` (P,) int32 and ``vertices`` (P, V, 3) float32, image
  pixels (x, y) and pixel-scaled relative depth, for the people whose estimator gave them
  (FrankMocap); empty (0, 0, 3) for native estimates.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import Stage
from smplicit.formats.body_estimates import BodyEstimateError, BodyEstimates
from smplicit.formats.frankmocap import CROP_SIZE, FrankMocapPrediction, parse_frankmocap

log = logging.getLogger(__name__)

__all__ = ["BODIES_FORMAT", "STAGE", "BodyInputConfig", "run"]

BODIES_FORMAT = "smplicit-bodies/1"


@dataclass(frozen=True)
class BodyInputConfig:
    """Configures the ``body_input`` stage."""

    min_score: float = 0.3
    """People whose detection score is below this are dropped. They are listed in
    ``dropped``; FrankMocap saves no scores, so its detections are all kept."""


def _is_json(data: bytes) -> bool:
    return data.removeprefix(b"\xef\xbb\xbf").lstrip()[:1] == b"{"  # a BOM is allowed


def _empty_vertices() -> dict[str, np.ndarray]:
    return {"ids": np.zeros(0, np.int32), "vertices": np.zeros((0, 0, 3), np.float32)}


def _native(data: bytes, image_size: tuple[int, int], cfg: BodyInputConfig):
    try:
        raw = json.loads(data.decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BodyEstimateError(f"body_estimates: not valid JSON ({exc})") from exc
    image = raw.get("image") if isinstance(raw, dict) else None
    where = f"body_estimates of {image!r}" if isinstance(image, str) else "body_estimates"
    estimates = BodyEstimates.from_dict(raw, where)
    if tuple(estimates.image_size) != image_size:
        raise BodyEstimateError(
            f"{where}: image_size and camera are {estimates.image_size[0]}x"
            f"{estimates.image_size[1]} but the image is {image_size[0]}x{image_size[1]} "
            "pixels (estimates of another image, or a resized image?)")
    kept = [p for p in estimates.people if p.score >= cfg.min_score]
    dropped = [{"id": p.id, "score": p.score,
                "reason": f"score {p.score:.3g} < min_score {cfg.min_score:.3g}"}
               for p in estimates.people if p.score < cfg.min_score]
    bodies = {"format": BODIES_FORMAT, "source": "native", "image": estimates.image,
              "image_size": list(image_size), "camera": estimates.camera.to_dict(),
              "registration_required": False, "people": [asdict(p) for p in kept],
              "dropped": dropped, "unusable_detections": []}
    return bodies, _empty_vertices()


def _frankmocap_person(detection) -> dict[str, Any]:
    scale, tx, ty = (float(v) for v in detection.camera)
    return {
        "id": detection.index + 1, "detection_index": detection.index, "body_model": "smpl",
        "shape": detection.betas, "pose": detection.pose, "transl": None,
        "bbox": detection.bbox, "score": None,
        "weak_perspective": {"s": scale, "tx": tx, "ty": ty,
                             "bbox_top_left": detection.bbox_top_left,
                             "bbox_scale_ratio": detection.bbox_scale_ratio,
                             "crop_size": CROP_SIZE},
        "joints_img": detection.joints_img,
        "vertices_img_source": detection.vertices_img_source,
    }


def _frankmocap(data: bytes, image_size: tuple[int, int]):
    prediction: FrankMocapPrediction = parse_frankmocap(
        data, source="body_estimates (FrankMocap prediction)")
    with_vertices = [d for d in prediction.detections if d.vertices_img is not None]
    vertices = _empty_vertices()
    if with_vertices:
        vertices = {"ids": np.array([d.index + 1 for d in with_vertices], np.int32),
                    "vertices": np.stack([d.vertices_img for d in with_vertices])
                    .astype(np.float32)}
    bodies = {"format": BODIES_FORMAT, "source": "frankmocap",
              "image": Path(prediction.image_path).name, "image_path": prediction.image_path,
              "image_size": list(image_size), "camera": None, "registration_required": True,
              "people": [_frankmocap_person(d) for d in prediction.detections],
              "dropped": [],
              "unusable_detections": [{"detection_index": u.index, "reason": u.reason}
                                      for u in prediction.unusable],
              "merged_detections": [{"detection_index": u.index, "reason": u.reason}
                                    for u in prediction.merged],
              "notes": list(prediction.notes)}
    for entry in bodies["merged_detections"]:
        log.info("detection %d %s", entry["detection_index"], entry["reason"])
    for note in prediction.notes:
        log.warning("%s", note)
    return bodies, vertices


def run(inputs: dict[str, Any], cfg: BodyInputConfig) -> dict[str, Any]:
    """inputs: ``body_estimates`` (bytes: native JSON or FrankMocap pickle), ``image``
    (H, W, 3) uint8, read for its size."""
    data = bytes(inputs["body_estimates"])
    height, width = inputs["image"].shape[:2]
    if _is_json(data):
        bodies, vertices = _native(data, (width, height), cfg)
    else:
        bodies, vertices = _frankmocap(data, (width, height))
    return {"body_predictions": bodies, "image_vertices": vertices}


STAGE = Stage(
    name="body_input", version="3",  # 3: repeated FrankMocap detections merged
    inputs=("body_estimates", "image"),
    outputs={"body_predictions": "json", "image_vertices": "npz"},
    config_cls=BodyInputConfig, run=run,
    description="validate the body estimates of an image (native JSON or FrankMocap)",
)
