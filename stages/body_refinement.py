"""Stage ``body_refinement``: move each body estimate onto its person's silhouette.

A few degrees of error per joint (any estimator's) shift feet and head by centimetres: the
re-rendered shoes and hair then miss their pixels. This stage refines every person's pose
and translation (shape untouched) against the segmentation (``smplicit.body.silhouette_fit``):
the body must not project onto background, and must reach the person's skin and
body-hugging garments (``cover_classes``; loose ones such as a skirt, a coat or hair may
stand off the body); and where the label scheme says which part of the body a skin label
shows (face, arms, legs) and for shoes, that part of the body must reach those pixels
(``part_regions``). Pixels of other people are not background (the body may be hidden
there). Where two refined bodies overlap in the image and the pixels there are clearly one
person's, that person must be in front (``smplicit.body.depth_order``): a pair in the wrong
order is moved apart along the camera rays, and the people moved are refined again from
their moved estimates. A lean towards the camera barely changes a silhouette, so each body
is also pulled to stand along the scene's up (``up``, ``fit.upright_prior``).

Inputs: ``estimated_bodies`` (json, ``stages.body_registration``), ``garment_masks``
(npz, ``stages.cloth_segmentation``), ``person_masks`` (npz, ``stages.person_masks``).

Output ``bodies`` (json, format ``smplicit-bodies/1``): ``estimated_bodies`` with each
person's ``pose`` and ``transl`` refined, the estimate kept as ``estimate: {pose, transl}``
and ``refinement: {outside_px, cover_px, parts_px: [before, after], parts_refined}`` (mean
pixel distances of the image terms, the parts' summed; how many parts were out of place and
refined), and ``depth_order``: the pairs the pixels order (``front``, ``behind`` ids, overlap
``cells`` each owns, ``gap_m`` the bodies' depth gap before, negative when it was wrong,
``moved_m`` how far each was moved), and ``up``: the scene's up the bodies were stood
along (null: none). ``iterations: 0`` passes the estimates through. Only the people
``person_masks`` kept are in ``people``; the others are listed in ``left_out`` (``id``,
``detection_index``, ``reason``) and every later stage ignores them.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from pipeline import Stage
from smplicit.body import BodyConfig, upright
from smplicit.body.depth_order import DepthOrderConfig, order_by_occlusion
from smplicit.body.joints import resolve_parts
from smplicit.body.silhouette_fit import (
    SilhouetteFitConfig,
    SilhouetteTargets,
    refine_to_silhouette,
)
from smplicit.core.clusters import GARMENT_CLASSES
from smplicit.formats.label_maps import SKIN_PARTS, GarmentMasks
from smplicit.geometry.camera import image_camera
from stages.common import person_bodies

__all__ = ["STAGE", "BodyRefinementConfig", "prior_up", "run"]


@dataclass(frozen=True)
class BodyRefinementConfig:
    """Configures the ``body_refinement`` stage."""

    body: BodyConfig = field(default_factory=BodyConfig)
    """Body model the estimates are posed with."""
    cover_classes: tuple[str, ...] = ("upper", "pants", "shoes")
    """Garment classes that hug the body: the body should reach their pixels (with skin)."""
    part_regions: dict[str, tuple[str, ...]] = field(default_factory=lambda: {
        "head": ("head",), "arms": ("arms", "hands"), "legs": ("legs", "feet"),
        "shoes": ("feet", "legs")})
    """Body parts the segmentation shows (the scheme's skin parts, ``SKIN_PARTS``, or a
    garment class that hugs one: shoes) -> the body regions whose vertices should reach their
    pixels (``smplicit.body.joints`` part names or aliases). {} turns the parts off."""
    fit: SilhouetteFitConfig = field(default_factory=SilhouetteFitConfig)
    """The refinement (iterations, priors; ``iterations: 0`` turns it off)."""
    depth_order: DepthOrderConfig = field(default_factory=DepthOrderConfig)
    """Occlusion order: a person the pixels show in front is put in front."""
    up: str = "auto"
    """The scene's up, which ``fit.upright_prior`` stands the bodies along: ``y`` (the
    frame's +-Y, where the estimates stand within 30 degrees of it), ``people`` (the mean of
    the estimates' up axes, the shared floor's normal; two people or more), ``auto`` (``y``
    for native bodies, whose world is Y-up; none for FrankMocap's, in a camera frame that
    may look down) or ``none``."""

    def parts(self) -> dict[str, tuple[str, ...]]:
        """``part_regions`` checked: known parts, known regions."""
        out = {}
        for name, regions in self.part_regions.items():
            if name not in SKIN_PARTS and name not in GARMENT_CLASSES:
                raise ValueError(f"body_refinement.part_regions: unknown part {name!r}; "
                                 f"expected one of {list(SKIN_PARTS)} or a garment class "
                                 f"{list(GARMENT_CLASSES)}")
            regions = (regions,) if isinstance(regions, str) else tuple(regions)
            try:
                resolve_parts(regions)
            except ValueError as exc:
                raise ValueError(f"body_refinement.part_regions.{name}: {exc}") from None
            out[name] = regions
        return out


def _kept_people(estimated: dict[str, Any], pm: dict[str, np.ndarray]) -> dict[str, Any]:
    """A copy of ``estimated`` with only the people ``person_masks`` kept; the others move to
    ``left_out`` with their reasons."""
    bodies = copy.deepcopy(estimated)
    kept = {int(i) for i in pm["ids"]}
    reasons = dict(zip((int(i) for i in pm.get("left_out_ids", ())),
                       (str(r) for r in pm.get("left_out_reasons", ())), strict=True))
    bodies["left_out"] = [
        {"id": p["id"], "detection_index": p.get("detection_index"),
         "reason": reasons.get(int(p["id"]), "no pixels of its own")}
        for p in bodies["people"] if int(p["id"]) not in kept]
    bodies["people"] = [p for p in bodies["people"] if int(p["id"]) in kept]
    return bodies


def _pairs_record(people: list, shifts: np.ndarray, pairs: list) -> list[dict[str, Any]]:
    return [{"front": people[p.front].id, "behind": people[p.behind].id,
             "cells": list(p.cells), "gap_m": round(p.gap_m, 4),
             "moved_m": [round(float(np.linalg.norm(shifts[i])), 4) for i in (p.front, p.behind)]}
            for p in pairs]


def prior_up(bodies: dict[str, Any], mode: str) -> torch.Tensor | None:
    """(3,) the scene's up for the upright prior (``BodyRefinementConfig.up``), or None."""
    if mode not in ("auto", "y", "people", "none"):
        raise ValueError(f"body_refinement.up: {mode!r} is not one of auto, y, people, none")
    roots = [p["pose"][0] for p in bodies["people"]]
    if mode == "auto":
        mode = "y" if bodies.get("source") == "native" else "none"
    if mode == "none" or mode == "people" and len(roots) < 2:
        return None
    up = upright.scene_up(roots, snap_deg=30.0 if mode == "y" else None)
    if mode == "y" and abs(up[1]) != 1.0:
        return None  # the estimates do not stand along Y: no Y-up world to stand them in
    return torch.tensor(up, dtype=torch.float32)


def run(inputs: dict[str, Any], cfg: BodyRefinementConfig) -> dict[str, Any]:
    """inputs: ``estimated_bodies``, ``garment_masks``, ``person_masks``; see the module doc."""
    part_regions = cfg.parts()
    pm = inputs["person_masks"]
    bodies = _kept_people(inputs["estimated_bodies"], pm)
    if cfg.fit.iterations <= 0 or not bodies["people"]:
        return {"bodies": bodies}
    masks = GarmentMasks.from_npz(inputs["garment_masks"])
    camera = image_camera(bodies, masks.frame)
    body, people = person_bodies(bodies, cfg.body)
    up = prior_up(bodies, cfg.up)
    bodies["up"] = None if up is None else [round(float(x), 6) for x in up]
    cover_any = masks.skin.copy()
    for cls in cfg.cover_classes:
        if cls in masks.classes:
            cover_any |= masks.masks[masks.classes.index(cls)]
    ids = [int(i) for i in pm["ids"]]
    owned = [np.asarray(pm["owned"], bool)[ids.index(p.id)] for p in people]
    parts = [] if cfg.fit.part_weight <= 0 else [
        (masks.skin_part(name) if name in SKIN_PARTS else masks.mask(name),
         body.region_mask(regions).numpy()) for name, regions in part_regions.items()]

    def refine(i: int, transl: torch.Tensor):
        targets = SilhouetteTargets(masks.background, owned[i] & cover_any,
                                    [(owned[i] & pixels, vertices) for pixels, vertices in parts])
        return refine_to_silhouette(body, people[i].shape, people[i].pose, transl, camera,
                                    targets, cfg.fit, up)

    results = [refine(i, p.transl) for i, p in enumerate(people)]
    # The order is judged on the refined bodies (the estimates' overlaps are off by their 2D
    # error); a person moved in depth is refined again from the moved estimate.
    shifts, pairs = np.zeros((len(people), 3)), []
    if cfg.depth_order.enabled and len(people) > 1:  # else nothing to order: no posing
        with torch.no_grad():
            vertices = [body(p.shape, r.pose, r.transl).vertices[0].numpy()
                        for p, r in zip(people, results, strict=True)]
        shifts, pairs = order_by_occlusion(vertices, camera, owned, cfg.depth_order)
    bodies["depth_order"] = _pairs_record(people, shifts, pairs)
    for i, shift in enumerate(shifts):
        if shift.any():
            results[i] = refine(i, people[i].transl + torch.from_numpy(shift).float()[None])
    entries = {int(p["id"]): p for p in bodies["people"]}
    for person, result in zip(people, results, strict=True):
        entry = entries[person.id]
        entry["estimate"] = {"pose": entry["pose"], "transl": entry["transl"]}
        entry["pose"] = result.pose[0].double().tolist()
        entry["transl"] = result.transl[0].double().tolist()
        entry["refinement"] = {"outside_px": list(result.outside_px),
                               "cover_px": list(result.cover_px),
                               "parts_px": list(result.parts_px),
                               "parts_refined": result.parts_refined}
    return {"bodies": bodies}


STAGE = Stage(
    name="body_refinement", version="6",  # 5: occlusion order; 6: upright prior
    inputs=("estimated_bodies", "garment_masks", "person_masks"),
    outputs={"bodies": "json"},
    config_cls=BodyRefinementConfig, run=run,
    description="refine each body's pose and translation against its silhouette",
)
