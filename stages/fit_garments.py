"""Stage ``fit_garments``: fit one garment code per detected garment of every person.

Per person and garment class c (upper, coat, pants, skirt, hair, shoes) with at least
``fit.min_pixels`` pixels on the person: the target pixels are
- positive: class c and owned by the person;
- unknown: owned by another person, labelled but owned by nobody, covered by a class
  that may lie over c (``garment_masks.occluded``, e.g. a coat over a T-shirt), or in a
  region of c too small to trust (``garment_masks.dropped``: a thin strand of hair is not
  evidence of no hair);
- negative: everything else of the person, and the background
(``GarmentMasks.target_pixels``; ``mesh_layers`` moves the outlines onto the same pixels).
A stray skirt on a person in pants that ``person_masks`` dropped (``lower_dropped``) is not
fitted, and its pixels are unknown for the pants.
Then ``smplicit.fitting.fit_person`` runs the paper's Eq. 2 for all of the person's garments
at once. A coat uses the upper-body model and starts from the open-jacket prototype, its
sleeve variants and the upper start regressor's code (``fit.coat_regress``). Upper
garments and pants start from their start regressor's code (``fit.start: regress``; the
regressors ship beside the weights as ``start_<cluster>.pt``, and their content is in the
cache key with the weights'); skirts are searched.

Inputs: ``bodies`` (json, refined by ``stages.body_refinement``), ``garment_masks`` (npz),
``person_masks`` (npz: which pixels each person owns; the bodies' depth and visibility are
rendered here, from the refined bodies).
Outputs: ``garment_fits`` (json, format ``smplicit-garment-fits/1``: per person ``id`` and
``garments``, each a ``smplicit.fitting.GarmentFit``: class, cluster, z_cut, z_style, losses,
``offset`` (metres in the canonical frame, or null; ``fit.offset_max``)); debug ``fit_curves``
(png, loss per iteration) and ``fit_points`` (png, projected sample points: green on the
garment's pixels, red elsewhere).
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from pipeline import Stage
from smplicit.body import BodyConfig
from smplicit.core.clusters import GARMENT_MODELS
from smplicit.core.model import GarmentModelConfig
from smplicit.fitting import FitConfig, GarmentTarget, fit_person
from smplicit.formats.label_maps import GarmentMasks
from smplicit.geometry.camera import image_camera
from stages.common import garment_model, person_bodies
from stages.person_masks import masks_for_person

__all__ = ["STAGE", "FitGarmentsConfig", "garment_targets", "run"]

FITS_FORMAT = "smplicit-garment-fits/1"
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FitGarmentsConfig:
    """Configures the ``fit_garments`` stage."""

    body: BodyConfig = field(default_factory=BodyConfig)
    """Body model the estimates are posed with."""
    garments: GarmentModelConfig = field(default_factory=GarmentModelConfig)
    """Garment weights: ours (``open``, default: the shipped ones) or the official ones."""
    fit: FitConfig = field(default_factory=FitConfig)
    """The paper's Eq. 2, all garments of a person in one batch: iterations, learning rates,
    sample points, ..."""


def garment_targets(masks: GarmentMasks, owned: np.ndarray, person: int,
                    fit: FitConfig) -> list[GarmentTarget]:
    """Targets of one person.

    Args:
        masks: the image's garment masks; owned: (P, H, W) bool pixels of each person;
        person: index into ``owned``; fit: its ``min_pixels`` (per class) is the smallest
        garment fitted.
    """
    mine = owned[person]
    targets = []
    for k, cls in enumerate(masks.classes):
        if (masks.masks[k] & mine).sum() < fit.for_class(cls).min_pixels:
            continue
        positive, negative = masks.target_pixels(cls, owned, person)
        targets.append(GarmentTarget(cls, GARMENT_MODELS.get(cls, cls), positive, negative,
                                     person_negative=mine & negative))
    return targets


def _curves_png(curves: dict[str, list[float]], size=(360, 200)) -> np.ndarray:
    from PIL import Image, ImageDraw

    img = Image.new("RGB", size, "white")
    draw = ImageDraw.Draw(img)
    colors = ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4"]
    values = [v for c in curves.values() for v in c]
    if values:
        hi = max(values) or 1.0
        for i, (name, c) in enumerate(curves.items()):
            pts = [(10 + j * (size[0] - 20) / max(len(c) - 1, 1),
                    size[1] - 20 - v / hi * (size[1] - 40)) for j, v in enumerate(c)]
            if len(pts) > 1:
                draw.line(pts, fill=colors[i % len(colors)], width=2)
            draw.text((10, 5 + 12 * i), name, fill=colors[i % len(colors)])
    return np.asarray(img)


def run(inputs: dict[str, Any], cfg: FitGarmentsConfig) -> dict[str, Any]:
    from smplicit.render.render import render_index
    from smplicit.render.scene import RenderMesh

    bodies = inputs["bodies"]
    masks = GarmentMasks.from_npz(inputs["garment_masks"])
    pm = inputs["person_masks"]
    camera = image_camera(bodies, masks.frame)
    model, _ = garment_model(cfg.body, cfg.garments)
    body, people = person_bodies(bodies, cfg.body)
    H, W = masks.background.shape
    # Depth and visibility of the bodies as they are here (body_refinement may have moved
    # them since person_masks rendered its visibility).
    if people:
        faces = body.faces.numpy()
        index = render_index([RenderMesh(f"p{p.id}", p.posed.vertices[0].numpy(), faces)
                              for p in people], camera)
        depth, nearest = index.depth, index.mesh_index
    else:
        depth = np.full((H, W), np.inf, np.float32)
        nearest = np.full((H, W), -1, np.int32)
    ids = [int(i) for i in pm["ids"]]
    owned = np.asarray(pm["owned"], bool)
    out_people, curves_all = [], {}
    points_img = np.full((H, W, 3), 255, np.uint8)
    available = set(model.available())
    for k, person in enumerate(people):
        t0 = time.perf_counter()
        idx = ids.index(person.id)
        targets = garment_targets(masks_for_person(masks, pm, idx), owned, idx, cfg.fit)
        no_weights = [t for t in targets if t.cluster not in available]
        targets = [t for t in targets if t.cluster in available]
        visible = nearest == k
        fits, debug = fit_person(model, person.shape, person.posed, targets, camera, depth,
                                 visible, cfg.fit)
        out_people.append({
            "id": person.id,
            "garments": [{"class": f.garment_class, **{k: v for k, v in asdict(f).items()
                                                       if k != "garment_class"}}
                         for f in fits],
            "not_fitted": [{"class": t.garment_class, "reason": "no sample point lands on it"}
                           for t in targets
                           if t.garment_class not in {f.garment_class for f in fits}]
                          + [{"class": t.garment_class,
                              "reason": f"no weights for the {t.cluster} cluster in "
                                        f"{model.weights_dir}"} for t in no_weights],
        })
        # Timings go to the log, not the artifact: identical inputs must give identical bytes.
        log.info("person %d: %d garments fitted in %.1f s", person.id, len(fits),
                 time.perf_counter() - t0)
        curves_all.update({f"p{person.id} {k}": v for k, v in debug["curves"].items()})
        for uv, pos in debug["points"].values():
            c = np.clip(uv.astype(int), 0, [W - 1, H - 1])
            points_img[c[:, 1], c[:, 0]] = np.where(pos[:, None], [40, 170, 60], [220, 40, 40])
    return {
        "garment_fits": {"format": FITS_FORMAT, "image": bodies.get("image"),
                         "people": out_people},
        "fit_curves": _curves_png(curves_all),
        "fit_points": points_img,
    }


STAGE = Stage(
    # 3: per-class streams, small regions unknown; 4: offsets; 5: bfloat16 trunk row-padded
    name="fit_garments", version="5",
    inputs=("bodies", "garment_masks", "person_masks"),
    outputs={"garment_fits": "json"},
    debug_outputs={"fit_curves": "png", "fit_points": "png"},
    config_cls=FitGarmentsConfig, run=run,
    description="fit one SMPLicit code per garment of every person (paper Eq. 2)",
)
