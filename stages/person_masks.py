"""Stage ``person_masks``: which pixels belong to which person.

Each body estimate is projected with the image's camera (exact index pass of all posed bodies,
so nearer bodies hide farther ones). With an instance map, every body is matched to the
instance it overlaps most (Hungarian assignment on IoU between the body's visible silhouette
and each instance); the person then owns that instance's pixels. Without an instance map (or
for a body no instance matches) the instance is derived: every labelled (non-background)
pixel goes to the body that is nearest to the camera there, and a labelled pixel that no body
covers (loose clothes, hair) to the closest body silhouette within ``assign_radius_px``.

Pixels of other people are *unknown* for a person's fitting, never negative: the fitting
stage reads ``owned`` and the other people's masks from this artifact.

Inputs: ``estimated_bodies`` (json, ``stages.body_registration``), ``garment_masks`` (npz),
``instances`` (npz).
Outputs: ``person_masks`` (npz): ``ids`` (P,) int32, ``owned`` (P, H, W) bool,
``body_visible`` (P, H, W) bool, ``matched_instance`` (P,) int32 (0: derived),
``match_iou`` (P,) float32; debug ``person_masks_preview`` (png).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.optimize import linear_sum_assignment

from pipeline import Stage
from smplicit.body import BodyConfig
from smplicit.formats.label_maps import GarmentMasks
from stages.common import image_camera, person_bodies

__all__ = ["STAGE", "PersonMasksConfig", "match_instances", "run"]


@dataclass(frozen=True)
class PersonMasksConfig:
    """Configures the ``person_masks`` stage."""

    body: BodyConfig = field(default_factory=BodyConfig)
    """Body model the estimates are posed with."""
    min_match_iou: float = 0.1
    """A body whose best instance overlaps it less than this (IoU) gets a derived mask."""
    assign_radius_px: float = 30.0
    """Derived masks: labelled pixels farther than this from every body stay unowned."""


def match_instances(
    body_visible: np.ndarray, instance_map: np.ndarray, instance_ids: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Assign instances to bodies, maximising total IoU.

    Args:
        body_visible: (P, H, W) bool visible silhouettes of the projected bodies.
        instance_map: (H, W) int instance ids (0 background).
        instance_ids: (K,) ids present in the map.
    Returns:
        matched (P,) int32 instance id per body (0 when unmatched), iou (P,) float32.
    """
    P, K = len(body_visible), len(instance_ids)
    matched = np.zeros(P, np.int32)
    best = np.zeros(P, np.float32)
    if P == 0 or K == 0:
        return matched, best
    inst = np.stack([instance_map == k for k in instance_ids])  # (K, H, W)
    flat_b = body_visible.reshape(P, -1).astype(np.float32)
    flat_i = inst.reshape(K, -1).astype(np.float32)
    inter = flat_b @ flat_i.T  # (P, K)
    union = flat_b.sum(1)[:, None] + flat_i.sum(1)[None] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    rows, cols = linear_sum_assignment(-iou)
    for r, c in zip(rows, cols):
        matched[r], best[r] = instance_ids[c], iou[r, c]
    return matched, best


def derive_owners(
    labelled: np.ndarray, body_owner: np.ndarray, radius: float
) -> np.ndarray:
    """Owner (person index + 1, 0 none) of every labelled pixel, from the body index pass.

    Args:
        labelled: (H, W) bool pixels with any non-background label.
        body_owner: (H, W) int, index + 1 of the body nearest the camera there, 0 none.
        radius: labelled pixels farther than this from every body stay unowned.
    """
    if not (body_owner > 0).any():
        return np.zeros_like(body_owner)
    dist, (iy, ix) = distance_transform_edt(body_owner == 0, return_indices=True)
    nearest = body_owner[iy, ix]
    return np.where(labelled & (dist <= radius), nearest, 0)


def run(inputs: dict[str, Any], cfg: PersonMasksConfig) -> dict[str, Any]:
    from smplicit.render.render import render_index
    from smplicit.render.scene import RenderMesh

    bodies = inputs["estimated_bodies"]
    masks = GarmentMasks.from_npz(inputs["garment_masks"])
    instances = inputs["instances"]
    H, W = masks.background.shape
    camera = image_camera(bodies)
    if (camera.width, camera.height) != (W, H):
        raise ValueError(
            f"camera is {camera.width}x{camera.height} but the segmentation is {W}x{H}"
        )
    body, people = person_bodies(bodies, cfg.body)
    P = len(people)
    if P:
        faces = body.faces.numpy()
        meshes = [RenderMesh(f"person{p.id}", p.posed.vertices[0].numpy(), faces)
                  for p in people]
        body_owner = render_index(meshes, camera).mesh_index + 1  # (H, W), 0 = none
    else:
        body_owner = np.zeros((H, W), np.int32)
    body_visible = np.stack([body_owner == i + 1 for i in range(P)]) if P else np.zeros(
        (0, H, W), bool)

    labelled = ~masks.background
    derived = derive_owners(labelled, body_owner, cfg.assign_radius_px)
    owned = np.stack([derived == i + 1 for i in range(P)]) if P else np.zeros((0, H, W), bool)
    matched = np.zeros(P, np.int32)
    iou = np.zeros(P, np.float32)
    if bool(instances["present"]) and P:
        inst_map = np.asarray(instances["instance_map"])
        matched, iou = match_instances(body_visible, inst_map, np.asarray(instances["ids"]))
        for i in range(P):
            if matched[i] and iou[i] >= cfg.min_match_iou:
                owned[i] = inst_map == matched[i]
            else:
                matched[i] = 0
    preview = np.zeros((H, W, 3), np.uint8)
    palette = np.array([[230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48],
                        [145, 30, 180], [70, 240, 240], [240, 50, 230], [210, 245, 60]])
    for i in range(P):
        preview[owned[i]] = palette[i % len(palette)]
        preview[body_visible[i] & ~owned[i]] = palette[i % len(palette)] // 3
    return {
        "person_masks": {
            "ids": np.array([p.id for p in people], np.int32),
            "owned": owned,
            "body_visible": body_visible,
            "matched_instance": matched,
            "match_iou": iou.astype(np.float32),
        },
        "person_masks_preview": preview,
    }


STAGE = Stage(
    name="person_masks", version="1",
    inputs=("estimated_bodies", "garment_masks", "instances"),
    outputs={"person_masks": "npz"},
    debug_outputs={"person_masks_preview": "png"},
    config_cls=PersonMasksConfig, run=run,
    description="match bodies to instances (or derive instances) and give each person its pixels",
)
