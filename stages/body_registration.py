"""Stage ``body_registration``: every person as a metric body of the pipeline's body model.

Native estimates (``source: native``) already are: they pass through unchanged. FrankMocap
predictions (weak perspective, SMPL) are lifted into one assumed pinhole camera per image
(``smplicit.formats.frankmocap.assumed_camera``: focal ``focal_factor`` x the longer image
side, at the origin) and then

- with ``body.model: smpl`` (your SMPL file): FrankMocap's betas and pose are used as they
  are; the translation is the mean offset of the lifted vertices (joints when the entry has
  no vertices) from the posed SMPL body;
- with ``body.model: anny`` (the open default): Anny's phenotypes, pose and translation are
  fitted to the lifted SMPL surface and joints (``smplicit.body.registration``), all people of
  the image in one batch; without vertices, to the joints alone.

A person whose residual exceeds ``max_surface_residual_mm`` / ``max_joint_residual_mm`` is
dropped with the reason; the rest go on.

A FrankMocap detection whose image-space points land mostly off the parse's labels
(``min_labelled_fraction``: a spectator the parse did not label) is dropped before
registration, so that it costs nothing.

Inputs: ``body_predictions`` (json, ``stages.body_input``), ``image_vertices`` (npz),
``garment_masks`` (npz, ``stages.cloth_segmentation``).

Output ``estimated_bodies`` (json, format ``smplicit-bodies/1``; ``stages.body_refinement``
then refines them into ``bodies``): as ``body_predictions`` for native input;
  for FrankMocap: ``camera`` (the assumed one), ``registration_required: false``,
  ``people`` with ``id``, ``detection_index``, ``body_model``, ``shape``, ``pose``, ``transl``,
  ``bbox``, ``score`` (1.0), ``registration`` {``surface_residual_mm``,
  ``joint_residual_mm``, ``method``}; ``dropped`` adds the people whose registration failed;
  ``unusable_detections`` as read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from pipeline import Stage
from smplicit.body import BodyConfig, build_body_model
from smplicit.body.joints import JOINT
from smplicit.body.registration import RegistrationConfig, RegistrationTarget, register_bodies
from smplicit.formats.frankmocap import LSP_JOINTS, assumed_camera, image_points_to_camera
from smplicit.formats.label_maps import GarmentMasks

__all__ = ["STAGE", "BodyRegistrationConfig", "run"]

_LSP_ROWS = sorted(LSP_JOINTS)
_LSP_SMPL = np.array([JOINT[LSP_JOINTS[i]] for i in _LSP_ROWS])


@dataclass(frozen=True)
class BodyRegistrationConfig:
    """Configures the ``body_registration`` stage."""

    body: BodyConfig = field(default_factory=BodyConfig)
    """``anny`` fits Anny to FrankMocap's SMPL; ``smpl`` uses its parameters."""
    focal_factor: float = 10.0
    """Assumed focal length of FrankMocap images, in longer image sides. Long, because
    FrankMocap's camera is orthographic (weak perspective)."""
    max_surface_residual_mm: float = 30.0
    """People whose registered body is farther than this (mean) from FrankMocap's surface are
    dropped."""
    max_joint_residual_mm: float = 60.0
    """People whose registered joints are farther than this (mean) from FrankMocap's are
    dropped."""
    fit: RegistrationConfig = field(default_factory=RegistrationConfig)
    """The Anny fit (iterations, learning rate, weights of the terms)."""
    min_labelled_fraction: float = 0.1
    """Share of a detection's image points that must lie on labelled pixels. A FrankMocap
    detection with fewer of its image-space vertices (or joints) on labelled pixels than this
    is left out before registration: a spectator the parse did not label costs nothing.
    (Those over someone's labels go on; ``person_masks`` decides.)"""


def labelled_fraction(points_img: np.ndarray, labelled: np.ndarray,
                      image_size: tuple[int, int]) -> float:
    """Share of FrankMocap image points (N, 2+; pixel centres at integers, in the
    ``image_size`` (W, H) frame) that land on ``labelled`` (h, w) pixels, which may be in a
    smaller working frame. Points off the picture count as unlabelled."""
    if len(points_img) == 0:
        return 0.0
    h, w = labelled.shape
    u = np.floor((points_img[:, 0] + 0.5) * w / image_size[0]).astype(np.int64)
    v = np.floor((points_img[:, 1] + 0.5) * h / image_size[1]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    hits = labelled[v[inside], u[inside]]
    return float(hits.sum()) / len(points_img)


def _lifted(person: dict, points_img: np.ndarray, camera) -> np.ndarray:
    wp = person["weak_perspective"]
    return image_points_to_camera(points_img, wp["s"], wp["bbox_scale_ratio"], camera)


def _register_smpl(body, people, vertices, joints) -> list[dict]:
    """FrankMocap's own SMPL parameters, translated onto the lifted points."""
    out = []
    for person, verts, jts in zip(people, vertices, joints, strict=True):
        shape = torch.from_numpy(np.asarray(person["shape"], np.float32).reshape(1, -1))
        pose = torch.from_numpy(np.asarray(person["pose"], np.float32).reshape(1, 24, 3))
        with torch.no_grad():
            posed = body(shape, pose)
        if verts is not None:
            ours = posed.vertices[0].double().numpy()
            target = verts
        else:
            ours = posed.joints[0, _LSP_SMPL].double().numpy()
            target = jts
        transl = (target - ours).mean(0)
        surface = (None if verts is None else
                   float(np.linalg.norm(ours + transl - verts, axis=1).mean() * 1000))
        joint_err = float(np.linalg.norm(posed.joints[0, _LSP_SMPL].double().numpy() + transl
                                         - jts, axis=1).mean() * 1000)
        out.append({"shape": person["shape"], "pose": person["pose"], "transl": transl,
                    "surface_residual_mm": surface, "joint_residual_mm": joint_err,
                    "method": "smpl parameters, translation fitted"})
    return out


def _register_fit(body, people, vertices, joints, cfg: BodyRegistrationConfig) -> list[dict]:
    targets = [RegistrationTarget(joints=jts, joint_index=_LSP_SMPL,
                                  init_pose=np.asarray(p["pose"], np.float64).reshape(24, 3),
                                  vertices=verts)
               for p, verts, jts in zip(people, vertices, joints, strict=True)]
    results = register_bodies(body, targets, cfg.fit)
    return [{"shape": r.shape, "pose": r.pose, "transl": r.transl,
             "surface_residual_mm": r.surface_residual_mm,
             "joint_residual_mm": r.joint_residual_mm,
             "method": ("fitted to surface and joints" if t.vertices is not None
                        else "fitted to joints alone (no vertices in the prediction)")}
            for r, t in zip(results, targets, strict=True)]


def run(inputs: dict[str, Any], cfg: BodyRegistrationConfig) -> dict[str, Any]:
    """inputs: ``body_predictions`` (json), ``image_vertices`` (npz), ``garment_masks``
    (npz); see the module doc."""
    predictions = inputs["body_predictions"]
    if not predictions.get("registration_required"):
        return {"estimated_bodies": predictions}
    width, height = predictions["image_size"]
    camera = assumed_camera((width, height), cfg.focal_factor)
    stored = inputs["image_vertices"]
    by_id = {int(i): v for i, v in zip(stored["ids"], stored["vertices"], strict=True)}
    masks = inputs.get("garment_masks")  # None (a caller without a parse): no screening
    labelled = None if masks is None else ~GarmentMasks.from_npz(masks).background
    people, screened = [], []
    for p in predictions["people"]:
        if labelled is None:
            people.append(p)
            continue
        points = by_id.get(int(p["id"]))
        points = np.asarray(p["joints_img"], np.float64) if points is None else points
        share = labelled_fraction(np.asarray(points), labelled, (width, height))
        if share >= cfg.min_labelled_fraction:
            people.append(p)
        else:
            screened.append({"id": p["id"], "detection_index": p["detection_index"],
                             "reason": f"no labelled pixels under it ({share:.0%} of its image "
                                       "points on labels): not registered"})
    vertices = [None if int(p["id"]) not in by_id else _lifted(p, by_id[int(p["id"])], camera)
                for p in people]
    joints = [_lifted(p, np.asarray(p["joints_img"], np.float64)[_LSP_ROWS], camera)
              for p in people]
    body = build_body_model(cfg.body)
    if not people:
        fits = []
    elif body.name == "smpl":
        fits = _register_smpl(body, people, vertices, joints)
    else:
        fits = _register_fit(body, people, vertices, joints, cfg)

    kept, dropped = [], list(predictions.get("dropped", [])) + screened
    for person, fit in zip(people, fits, strict=True):
        residuals = {"surface_residual_mm": fit["surface_residual_mm"],
                     "joint_residual_mm": fit["joint_residual_mm"], "method": fit["method"]}
        surface, joint = fit["surface_residual_mm"], fit["joint_residual_mm"]
        reason = None
        if surface is not None and not surface <= cfg.max_surface_residual_mm:
            reason = (f"registration failed: surface residual {surface:.1f} mm > "
                      f"max_surface_residual_mm {cfg.max_surface_residual_mm:g}")
        elif not joint <= cfg.max_joint_residual_mm:
            reason = (f"registration failed: joint residual {joint:.1f} mm > "
                      f"max_joint_residual_mm {cfg.max_joint_residual_mm:g}")
        if reason:
            dropped.append({"id": person["id"], "detection_index": person["detection_index"],
                            "reason": reason, "registration": residuals})
            continue
        kept.append({"id": person["id"], "detection_index": person["detection_index"],
                     "body_model": body.name,
                     "shape": np.asarray(fit["shape"], np.float64).tolist(),
                     "pose": np.asarray(fit["pose"], np.float64).reshape(24, 3).tolist(),
                     "transl": np.asarray(fit["transl"], np.float64).tolist(),
                     "bbox": person.get("bbox"), "score": 1.0, "registration": residuals})
    bodies = dict(predictions)
    bodies.update(camera=camera.to_dict(), registration_required=False, people=kept,
                  dropped=dropped, focal_factor=cfg.focal_factor)
    return {"estimated_bodies": bodies}


STAGE = Stage(
    name="body_registration", version="2",  # 2: spectators screened out first
    inputs=("body_predictions", "image_vertices", "garment_masks"),
    outputs={"estimated_bodies": "json"},
    config_cls=BodyRegistrationConfig, run=run,
    description="express every person as a metric body of the pipeline's body model "
                "(FrankMocap predictions registered; native estimates pass through)",
)
