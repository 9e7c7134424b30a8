"""Stage ``body_refinement``: move each body estimate onto its person's silhouette.

A few degrees of error per joint (any estimator's) shift feet and head by centimetres: the
re-rendered shoes and hair then miss their pixels. This stage refines every person's pose
and translation (shape untouched) against the segmentation (``smplicit.body.silhouette_fit``):
the body must not project onto background, and must reach the person's skin and
body-hugging garments (``cover_classes``; loose ones such as a skirt, a coat or hair may
stand off the body). Pixels of other people are not background (the body may be hidden
there).

Inputs: ``estimated_bodies`` (json, ``stages.body_registration``), ``garment_masks``
(npz, ``stages.cloth_segmentation``), ``person_masks`` (npz, ``stages.person_masks``).

Output ``bodies`` (json, format ``smplicit-bodies/1``): ``estimated_bodies`` with each
person's ``pose`` and ``transl`` refined, the estimate kept as ``estimate: {pose, transl}``
and ``refinement: {outside_px: [before, after], cover_px: [before, after]}`` (mean pixel
distances of the two image terms). ``iterations: 0`` passes the estimates through.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline import Stage
from smplicit.body import BodyConfig
from smplicit.body.silhouette_fit import SilhouetteFitConfig, refine_to_silhouette
from smplicit.formats.label_maps import GarmentMasks
from stages.common import image_camera, person_bodies

__all__ = ["STAGE", "BodyRefinementConfig", "run"]


@dataclass(frozen=True)
class BodyRefinementConfig:
    """Configures the ``body_refinement`` stage."""

    body: BodyConfig = field(default_factory=BodyConfig)
    """Body model the estimates are posed with."""
    cover_classes: tuple[str, ...] = ("upper", "pants", "shoes")
    """Garment classes that hug the body: the body should reach their pixels (with skin)."""
    fit: SilhouetteFitConfig = field(default_factory=SilhouetteFitConfig)
    """The refinement (iterations, priors; ``iterations: 0`` turns it off)."""


def run(inputs: dict[str, Any], cfg: BodyRefinementConfig) -> dict[str, Any]:
    """inputs: ``estimated_bodies``, ``garment_masks``, ``person_masks``; see the module doc."""
    estimated = inputs["estimated_bodies"]
    bodies = copy.deepcopy(estimated)
    if cfg.fit.iterations <= 0 or not estimated.get("people"):
        return {"bodies": bodies}
    masks = GarmentMasks.from_npz(inputs["garment_masks"])
    pm = inputs["person_masks"]
    camera = image_camera(estimated)
    body, people = person_bodies(estimated, cfg.body)
    cover_any = masks.skin.copy()
    for cls in cfg.cover_classes:
        if cls in masks.classes:
            cover_any |= masks.masks[masks.classes.index(cls)]
    ids = [int(i) for i in pm["ids"]]
    owned = np.asarray(pm["owned"], bool)
    entries = {int(p["id"]): p for p in bodies["people"]}
    for person in people:
        entry = entries[person.id]
        cover = owned[ids.index(person.id)] & cover_any
        result = refine_to_silhouette(body, person.shape, person.pose, person.transl, camera,
                                      masks.background, cover, cfg.fit)
        entry["estimate"] = {"pose": entry["pose"], "transl": entry["transl"]}
        entry["pose"] = result.pose[0].double().tolist()
        entry["transl"] = result.transl[0].double().tolist()
        entry["refinement"] = {"outside_px": list(result.outside_px),
                               "cover_px": list(result.cover_px)}
    return {"bodies": bodies}


STAGE = Stage(
    name="body_refinement", version="1",
    inputs=("estimated_bodies", "garment_masks", "person_masks"),
    outputs={"bodies": "json"},
    config_cls=BodyRefinementConfig, run=run,
    description="refine each body's pose and translation against its silhouette",
)
