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

Detections ``person_masks`` would leave out are left out first, so that they cost nothing
(``screen``): its rules (``ownership``: instance matching, derived masks, the share of the
silhouette on labels) are applied to the detections' silhouettes splatted from their lifted
image vertices (``smplicit.render.splat``), nearer ones hiding farther ones. A spectator
with no labels under it, or standing behind a labelled person whose instance another
detection won, is not registered. A detection without vertices is screened by the share of
its image joints on labelled pixels (``min_labelled_fraction``).

Inputs: ``body_predictions`` (json, ``stages.body_input``), ``image_vertices`` (npz),
``garment_masks`` (npz, ``stages.cloth_segmentation``), ``instances`` (npz, the same).

Output ``estimated_bodies`` (json, format ``smplicit-bodies/1``; ``stages.body_refinement``
then refines them into ``bodies``): as ``body_predictions`` for native input;
  for FrankMocap: ``camera`` (the assumed one), ``registration_required: false``,
  ``people`` with ``id``, ``detection_index``, ``body_model``, ``shape``, ``pose``, ``transl``,
  ``bbox``, ``score`` (1.0), ``registration`` {``surface_residual_mm``,
  ``joint_residual_mm``, ``method``}; ``dropped`` adds the people whose registration failed;
  ``unusable_detections`` as read.
"""

from __future__ import annotations

import logging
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
from smplicit.render.splat import splat_index
from stages.person_masks import (
    OwnershipConfig,
    assign_pixels,
    instances_or_regions,
    left_out_reasons,
)

__all__ = ["STAGE", "BodyRegistrationConfig", "run"]

log = logging.getLogger(__name__)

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
    screen: bool = True
    """Leave out, before registration, the detections ``person_masks`` would leave out."""
    ownership: OwnershipConfig = field(default_factory=OwnershipConfig)
    """The rules of the screen: ``person_masks``'s own (keep the two alike)."""
    splat_radius_m: float = 0.015
    """Screen: each image vertex covers a disc of this radius (about SMPL's vertex spacing)."""
    min_labelled_fraction: float = 0.1
    """Screen of a detection without vertices: the share of its image joints that must lie
    on labelled pixels."""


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


def _screen(people: list[dict], lifted: dict[int, np.ndarray], masks: dict | None,
            instances: dict | None, camera, cfg: BodyRegistrationConfig
            ) -> tuple[list[dict], list[dict]]:
    """The detections to register, and those left out before registration (with reasons).

    Args:
        people: the predictions' people.
        lifted: person id -> (6890, 3) lifted image vertices, for those that have them.
        masks: the ``garment_masks`` artifact, or None (nothing to screen against).
        instances: the ``instances`` artifact, or None (as an image without a map).
        camera: the assumed camera, in the image's own frame.
    """
    if masks is None or not cfg.screen:
        return list(people), []
    labelled = ~GarmentMasks.from_npz(masks).background
    h, w = labelled.shape
    reasons: dict[int, str] = {}
    splatted = [p for p in people if int(p["id"]) in lifted]
    if splatted:
        view = camera if (w, h) == (camera.width, camera.height) else camera.resized(w, h)
        clouds = [lifted[int(p["id"])] for p in splatted]
        index = splat_index(clouds, view, cfg.splat_radius_m).mesh_index
        given = instances is not None and bool(instances["present"])
        instance_map, instance_ids = instances_or_regions(instances, labelled)

        def silhouette(c: int) -> np.ndarray:
            return splat_index([clouds[c]], view, cfg.splat_radius_m).mesh_index >= 0

        own = assign_pixels(index + 1, len(clouds), labelled, instance_map, instance_ids,
                            silhouette, cfg.ownership, derive_unmatched=given)
        names = [f"detection {p['detection_index']}" for p in splatted]
        verdicts = left_out_reasons(own, labelled, given, names, cfg.ownership)
        for p, reason in zip(splatted, verdicts, strict=True):
            if reason is not None:
                reasons[int(p["id"])] = f"{reason}; judged on its image vertices: not registered"
    size = (camera.width, camera.height)
    for p in people:
        if int(p["id"]) in lifted:
            continue
        share = labelled_fraction(np.asarray(p["joints_img"], np.float64), labelled, size)
        if share < cfg.min_labelled_fraction:
            reasons[int(p["id"])] = (f"no labelled pixels under it ({share:.0%} of its image "
                                     "joints on labels): not registered")
    kept = [p for p in people if int(p["id"]) not in reasons]
    screened = [{"id": p["id"], "detection_index": p["detection_index"],
                 "reason": reasons[int(p["id"])]} for p in people if int(p["id"]) in reasons]
    for record in screened:
        log.info("detection %s left out: %s", record["detection_index"], record["reason"])
    return kept, screened


def run(inputs: dict[str, Any], cfg: BodyRegistrationConfig) -> dict[str, Any]:
    """inputs: ``body_predictions`` (json), ``image_vertices`` (npz), ``garment_masks``
    (npz), ``instances`` (npz); see the module doc."""
    predictions = inputs["body_predictions"]
    if not predictions.get("registration_required"):
        return {"estimated_bodies": predictions}
    width, height = predictions["image_size"]
    camera = assumed_camera((width, height), cfg.focal_factor)
    stored = inputs["image_vertices"]
    by_id = {int(i): v for i, v in zip(stored["ids"], stored["vertices"], strict=True)}
    lifted = {int(p["id"]): _lifted(p, by_id[int(p["id"])], camera)
              for p in predictions["people"] if int(p["id"]) in by_id}
    people, screened = _screen(predictions["people"], lifted, inputs.get("garment_masks"),
                               inputs.get("instances"), camera, cfg)
    vertices = [lifted.get(int(p["id"])) for p in people]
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
    name="body_registration", version="3",  # 3: person_masks' rules before registering
    inputs=("body_predictions", "image_vertices", "garment_masks", "instances"),
    outputs={"estimated_bodies": "json"},
    config_cls=BodyRegistrationConfig, run=run,
    description="express every person as a metric body of the pipeline's body model "
                "(FrankMocap predictions registered; native estimates pass through)",
)
