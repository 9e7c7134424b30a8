"""Stage ``mesh_layers``: mesh every fitted garment, resolve the layers, pose them.

Per person and garment of ``garment_fits`` (in ``LAYERS`` order, so inner layers come first);
steps 1-4 are ``smplicit.core.dressing`` (the editor uses them too):

1. ``SMPLicit.mesh_canonical``: the garment's iso-shell in its cluster's canonical pose on
   this person's body, projected onto the learned surface, small components and the
   second sheet of a closed shell dropped (optionally Laplacian-smoothed).
2. Layer resolution in that canonical pose (``smplicit.geometry.layers``): the garment is pushed out
   of this person's canonical body to ``clearance_mm``, and out of its inner garment layers
   (a coat out of the upper garment, a skirt out of the pants) to their offset +
   ``clearance_mm``. Done before posing, so the closest-vertex skinning keeps it.
3. ``SMPLicit.pose_mesh``: into the world frame of the ``bodies`` camera.
4. Tops over bottoms, posed (``smplicit.geometry.layers``, step 3): over the torso and legs, the
   pants and skirt pulled in under the upper garment and coat, then the upper and the coat pushed
   out over what is left in the way (the coat also over the moved upper). The fit ends a
   top's hem where it sees the bottom; the bottom's waistband runs on unseen under it and
   must not show through.

5. Outlines onto the pixels (``smplicit.fitting.outline_refine``, ``outline``): with every person's
   layers in the scene, each garment's visible outline is moved across the view, a few pixels
   at most, onto the outline of its pixels (``GarmentMasks.target_pixels``, the fit's
   targets), the rest of the mesh following smoothly. The codes fit the shapes the model
   knows, on a body a few pixels off; this takes up the last pixels along the outlines.
   ``outline.rounds: 0`` leaves the meshes as the codes give them (and skips step 6).
6. The body inside again: where an outline moved a garment into its (posed) body, the
   vertices are pushed back out to ``clearance_mm`` (``smplicit.geometry.layers.push_outside``). A
   body a few pixels off would otherwise show through the garment that now sits on its pixels.
7. Vertex colours (``color_source: image``, ``smplicit.render.vertex_colors``): each vertex
   seen in the photo (depth test against every person's layers, on its class's parse
   pixels, away from edges) takes the image's colour there; hidden ones are filled from the
   nearest seen ones and smoothed.

Shoes: the cluster models the left shoe; the right one is its mirror image (``mirror_x`` in
the canonical T-pose, resolved against the body again), both posed and merged into one
``shoes`` layer. A garment whose field never reaches the iso level (or lies below it in the
whole box) gives no mesh: it is skipped and listed under the person's ``empty_layers``.

Inputs: ``image`` (step 7), ``bodies`` (json, ``stages.body_refinement``), ``garment_masks`` (npz,
``stages.cloth_segmentation``) and ``person_masks`` (npz, ``stages.person_masks``): step 5's
pixels, ``garment_fits`` (json, ``smplicit-garment-fits/1``: per person ``id`` and
``garments``, each with ``class``, ``cluster``, ``z_cut`` (list or null), ``z_style``,
``loss``, ``iterations``, optionally ``offset``: 3 metres the canonical mesh is moved by
before step 2, ``FitConfig.offset_max``).
Outputs: ``layered_meshes`` (npz, ``stages.mesh_export``: ``p{P}__{L}__v`` float32 world
vertices, ``p{P}__{L}__f`` int32 faces; ``body`` always, the garments that meshed; step 7's
``p{P}__{L}__c`` uint8 sRGB colours), ``meshes`` (bundle: ``person{P}.glb`` with one named node
per layer, skinned to the body's joints and coloured (``smplicit.gltf``: a skin-aware viewer
shows the fitted pose, one that ignores skins the canonical bind pose), ``person{P}_{L}.obj``
posed),
``parameters`` (json, ``smplicit-mesh-parameters/1``: ``camera``, the image's own, and
``working_camera``, the masks' (``cloth_segmentation.max_side``), body model, per person shape,
pose, transl and every garment's z (and offset), meshing settings and weight hashes: what
rebuilds the meshes up to step 5, which needs the masks too; per garment ``outline``:
``smplicit.fitting.outline_refine.OutlineStats``; ``empty_layers``; ``vertex_colors``: per person
and layer what step 7 saw and how it filled the rest); debug ``outline_steps`` (png:
step 5's first round, each outline vertex at its pixel, green stepping out, red in).

The garment weights are files, not inputs; the cache key sees them through their content
hashes (``GarmentModelConfig.cache_content``), and ``parameters`` records the sha256 of the
ones used.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from pipeline import Stage
from smplicit.body import BodyConfig
from smplicit.core.dressing import (
    SPREAD_EDGES,
    DressConfig,
    PersonLayers,
    body_inside_again,
)
from smplicit.core.dressing import mesh_person as dress_person
from smplicit.core.model import GarmentModelConfig, SMPLicit
from smplicit.core.precision import check_dtype_name
from smplicit.fitting.outline_refine import OutlineConfig, OutlineTarget, refine_outlines
from smplicit.formats.label_maps import GarmentMasks
from smplicit.geometry.camera import image_camera
from smplicit.gltf import skin_for_layers, srgb_to_linear
from smplicit.render.vertex_colors import (
    VertexColorConfig,
    layer_label_ids,
    sample_vertex_colors,
)
from stages.common import PersonBody, garment_model, person_bodies
from stages.fit_garments import FITS_FORMAT
from stages.mesh_export import LAYER_CLASS, export_bundle, layered_to_npz
from stages.person_masks import masks_for_person

__all__ = ["PARAMETERS_FORMAT", "SPREAD_EDGES", "STAGE", "MeshLayersConfig",
           "PersonLayers", "garment_model", "mesh_person", "run"]

log = logging.getLogger("stages.mesh_layers")

PARAMETERS_FORMAT = "smplicit-mesh-parameters/1"
_COARSE = 32  # mesh_udf's first grid: the resolution must be 32 * 2^k


@dataclass(frozen=True)
class MeshLayersConfig:
    """Configures the ``mesh_layers`` stage."""

    body: BodyConfig = field(default_factory=BodyConfig)
    """Body model the estimates are posed with."""
    garments: GarmentModelConfig = field(default_factory=GarmentModelConfig)
    """Garment weights: ours (``open``, default: the shipped ones) or the official ones."""
    resolution: int = 128
    """Cells per axis of each garment's meshing grid (32 * 2^k; shoes, in their small box,
    half of it: ``ClusterSpec.grid_divisor``)."""
    clearance_mm: float = 3.0
    """Gap kept between the body and every garment, and between stacked garments, mm."""
    smooth_iterations: int = 0
    """Laplacian smoothing steps on each canonical garment mesh before layer resolution."""
    outline: OutlineConfig = field(default_factory=OutlineConfig)
    """Step 5: the garments' outlines moved onto their pixels (``rounds: 0`` turns it off)."""
    band_dtype: str = "auto"
    """Precision of step 1's narrow-band evaluation and of the projection's first step:
    ``auto`` (bfloat16 where this CPU runs it faster, ``smplicit.core.precision``), ``float32`` or
    ``bfloat16``. The projection's last step is float32 whatever this says."""
    projection_grad_dtype: str = "auto"
    """Precision of the projection's backward pass (same choices)."""
    color_source: str = "image"
    """Step 7, the layers' vertex colours: ``image`` (sampled from the photo where each vertex
    is seen, the rest filled from what is seen; ``smplicit.render.vertex_colors``) or
    ``none`` (the GLBs and renders use one flat colour per layer)."""
    vertex_colors: VertexColorConfig = field(default_factory=VertexColorConfig)
    """How step 7 samples and fills the colours."""
    skin_influences: int = 8
    """Joints per vertex in the skinned GLBs (``smplicit.gltf``): 8 carries the project's
    skinning exactly into any pose (JOINTS_0 and JOINTS_1); 4, the first set alone, is off by
    up to ~2 mm on garments and ~4.5 mm on the body away from the fitted pose."""

    def __post_init__(self) -> None:
        for name in ("band_dtype", "projection_grad_dtype"):
            check_dtype_name(getattr(self, name), name)

    def cache_content(self) -> dict[str, str]:
        """What ``auto`` precisions mean on this machine, for the pipeline's cache keys."""
        return self.dress().precision_record()["precision_resolved"]

    def dress(self) -> DressConfig:
        """The meshing and layering settings of steps 1-4 (``smplicit.core.dressing``)."""
        return DressConfig(self.resolution, self.clearance_mm, self.smooth_iterations,
                           self.band_dtype, self.projection_grad_dtype)


def mesh_person(model: SMPLicit, person: PersonBody, garments: list[dict[str, Any]],
                cfg: MeshLayersConfig) -> PersonLayers:
    """Steps 1-4 for one person (``smplicit.core.dressing.mesh_person``)."""
    return dress_person(model, person, garments, cfg.dress())


# -- validation ----------------------------------------------------------------------------------
def _check_config(cfg: MeshLayersConfig) -> None:
    r = cfg.resolution
    if not (isinstance(r, int) and r >= _COARSE and r % _COARSE == 0
            and (r // _COARSE) & (r // _COARSE - 1) == 0):
        raise ValueError(f"mesh_layers.resolution: expected 32 * 2^k (32, 64, 128, 256...), "
                         f"got {r!r}")
    if not (np.isfinite(cfg.clearance_mm) and cfg.clearance_mm >= 0):
        raise ValueError(f"mesh_layers.clearance_mm: expected >= 0, got {cfg.clearance_mm}")
    if cfg.color_source not in ("image", "none"):
        raise ValueError(f"mesh_layers.color_source: expected image or none, got "
                         f"{cfg.color_source!r}")
    if cfg.skin_influences not in (4, 8):
        raise ValueError(f"mesh_layers.skin_influences: expected 4 or 8, got "
                         f"{cfg.skin_influences!r}")
    if cfg.smooth_iterations < 0:
        raise ValueError(f"mesh_layers.smooth_iterations: expected >= 0, got "
                         f"{cfg.smooth_iterations}")
    try:
        cfg.outline.check()
    except ValueError as exc:
        raise ValueError(f"mesh_layers.{exc}") from None


def _fits_by_person(fits: dict[str, Any], ids: list[int]) -> dict[int, list[dict[str, Any]]]:
    if fits.get("format") != FITS_FORMAT:
        raise ValueError(f"garment_fits: expected format {FITS_FORMAT!r}, got "
                         f"{fits.get('format')!r}")
    out: dict[int, list[dict[str, Any]]] = {}
    for person in fits.get("people", []):
        pid = int(person["id"])
        if pid in out:
            raise ValueError(f"garment_fits: person {pid} is listed twice")
        out[pid] = list(person.get("garments", []))
    unknown = sorted(set(out) - set(ids))
    if unknown:
        raise ValueError(f"garment_fits: people {unknown} are not in bodies (ids {ids})")
    return out


def _outlines(layered: dict[int, dict[str, tuple[np.ndarray, np.ndarray]]],
              people_out: list[dict[str, Any]], inputs: dict[str, Any], masks: GarmentMasks,
              camera, cfg: OutlineConfig) -> np.ndarray:
    """Step 5 of the module doc, in place on ``layered``; each garment's record gets its
    ``outline`` stats. ``camera`` is in the masks' frame. Returns the debug picture
    ``outline_steps``."""
    ids = [int(i) for i in inputs["person_masks"]["ids"]]
    owned = np.asarray(inputs["person_masks"]["owned"], bool)
    meshes, targets, owners = [], [], []
    for person in sorted(layered):
        k = ids.index(person) if person in ids else None
        mine = None if k is None else masks_for_person(masks, inputs["person_masks"], k)
        for layer, mesh in layered[person].items():
            target = None
            garment = LAYER_CLASS.get(layer)
            if garment in masks.classes and mine is not None:
                target = OutlineTarget(*mine.target_pixels(garment, owned, k))
            meshes.append(mesh)
            targets.append(target)
            owners.append((person, layer))
    t0 = time.perf_counter()
    vertices, stats = refine_outlines(meshes, targets, camera, cfg)
    records = {(p["id"], g["class"]): g for p in people_out for g in p["garments"]}
    for (person, layer), v, stat in zip(owners, vertices, stats):
        layered[person][layer] = (v, layered[person][layer][1])
        if stat is not None and (person, layer) in records:
            records[person, layer]["outline"] = stat.to_dict()
    log.info("outlines onto the pixels: %d garments, %d rounds, %.2f s",
             sum(s is not None for s in stats), cfg.rounds, time.perf_counter() - t0)
    return _outline_picture(masks, stats)


def _outline_picture(masks: GarmentMasks, stats: list) -> np.ndarray:
    """(H, W, 3) uint8 debug picture of step 5's first round: the garment pixels light grey,
    each outline vertex at its pixel, green where it stepped out, red in, black about still."""
    picture = np.full((*masks.background.shape, 3), 255, np.uint8)
    picture[masks.masks.any(0)] = (215, 215, 215)
    H, W = masks.background.shape
    for stat in stats:
        if stat is None or stat.first_steps is None or not len(stat.first_steps):
            continue
        u, v, step = stat.first_steps.T
        j = np.clip(u.astype(np.int64), 0, W - 1)
        i = np.clip(v.astype(np.int64), 0, H - 1)
        colour = np.where((step > 0.25)[:, None], [30, 160, 50],
                          np.where((step < -0.25)[:, None], [210, 40, 40], [0, 0, 0]))
        picture[i, j] = colour
    return picture


# -- the stage -----------------------------------------------------------------------------------
def run(inputs: dict[str, Any], cfg: MeshLayersConfig) -> dict[str, Any]:
    """inputs: ``image``, ``bodies``, ``garment_masks``, ``person_masks``, ``garment_fits``;
    see the module doc."""
    _check_config(cfg)
    bodies = inputs["bodies"]
    # Meshes are posed in this camera's world frame; the outline step works in the masks'.
    masks = GarmentMasks.from_npz(inputs["garment_masks"])
    image_cam = image_camera(bodies)
    camera = image_camera(bodies, masks.frame)
    body, people = person_bodies(bodies, cfg.body)
    fits = _fits_by_person(inputs["garment_fits"], [p.id for p in people])
    model, hashes = garment_model(cfg.body, cfg.garments)
    entries = {int(p["id"]): p for p in bodies["people"]}
    layered, people_out, bind = {}, [], {}
    for person in people:
        result = mesh_person(model, person, fits.get(person.id, []), cfg)
        layered[person.id] = result.layers
        bind[person.id] = result.canonical
        entry = entries[person.id]
        people_out.append({
            "id": person.id, "body_model": body.name, "shape": entry["shape"],
            "pose": entry["pose"], "transl": entry["transl"], "garments": result.garments,
            "layers": list(result.layers), "empty_layers": result.empty_layers})
    picture = np.full((camera.height, camera.width, 3), 255, np.uint8)
    if cfg.outline.rounds > 0:
        picture = _outlines(layered, people_out, inputs, masks, camera, cfg.outline)
        for person in people_out:
            body_inside_again(layered[person["id"]], person["garments"],
                               cfg.clearance_mm / 1000.0)
    used = sorted({g["cluster"] for p in people_out for g in p["garments"]})
    parameters = {
        "format": PARAMETERS_FORMAT, "image": bodies.get("image"),
        "camera": image_cam.to_dict(), "working_camera": camera.to_dict(),
        "body_model": body.name, "body": asdict(cfg.body),
        "meshing": {"resolution": cfg.resolution, "clearance_mm": cfg.clearance_mm,
                    "smooth_iterations": cfg.smooth_iterations, "outline": asdict(cfg.outline),
                    **cfg.dress().precision_record(),
                    "garments": asdict(cfg.garments)},
        "weights_sha256": {c: hashes.get(c) for c in used},
        "people": people_out,
        "empty_layers": [{"person": p["id"], "layer": la} for p in people_out
                         for la in p["empty_layers"]],
    }
    colors = _vertex_colors(layered, inputs, masks, camera, cfg, parameters)
    return {"layered_meshes": layered_to_npz(layered, colors),
            "meshes": export_bundle(layered, skins=_skins(body, people, bind, layered, cfg),
                                    vertex_colors=_glb_colors(colors)),
            "parameters": parameters, "outline_steps": picture}


def _skins(body, people: list[PersonBody], bind, layered, cfg: MeshLayersConfig) -> dict:
    """Per person the ``SkinData`` of the GLB: bound to the canonical meshes, posed to
    reproduce the final ones exactly (steps 4-6 moved them after posing)."""
    return {p.id: skin_for_layers(body, p.shape, p.pose, p.transl, bind[p.id],
                                  cfg.skin_influences,
                                  posed={la: v for la, (v, _) in layered[p.id].items()})
            for p in people}


def _vertex_colors(layered, inputs: dict[str, Any], masks: GarmentMasks, camera,
                   cfg: MeshLayersConfig, parameters: dict[str, Any]) -> dict | None:
    """Step 7: every layer's vertex colours from the photo (``color_source: image``), seen
    through the working camera, restricted to the parse's pixels of its class; what was seen
    and filled goes into ``parameters["vertex_colors"]``."""
    if cfg.color_source == "none" or not layered:
        return None
    pm = inputs["person_masks"]
    regions = {int(pid): np.asarray(pm["owned"][k], bool)
               for k, pid in enumerate(np.asarray(pm["ids"]))}
    try:
        labels = layer_label_ids(masks.scheme)
    except (OSError, ValueError, KeyError) as exc:  # a scheme without skin/garment names
        log.warning("vertex colours without the parse (%s): %s", masks.scheme, exc)
        labels = None
    coloring = sample_vertex_colors(layered, np.asarray(inputs["image"]), camera,
                                    cfg.vertex_colors,
                                    label_map=None if labels is None else masks.label_map,
                                    layer_labels=labels, person_regions=regions)
    parameters["vertex_colors"] = coloring.records_json()
    return coloring.colors


def _glb_colors(colors: dict | None) -> dict | None:
    """sRGB uint8 vertex colours -> the linear COLOR_0 glTF holds."""
    if colors is None:
        return None
    return {pid: {la: srgb_to_linear(c) for la, c in layers.items()}
            for pid, layers in colors.items()}


STAGE = Stage(
    # 2: one sheet per closed shell; 3: bfloat16 band; 4: band_dilate, bfloat16 first step;
    # 5: tops over bottoms; 6: outlines onto the pixels; 7: then the body inside again;
    # 8: precision per machine (recorded in parameters); 9: tracked band, shell projection;
    # 10: skinned GLBs; 11: vertex colours from the image; 12: bfloat16 band without the
    # live-unit selection (bfloat16 meshes are not identical to 11's)
    name="mesh_layers", version="12",
    inputs=("image", "bodies", "garment_masks", "person_masks", "garment_fits"),
    outputs={"layered_meshes": "npz", "meshes": "bundle", "parameters": "json"},
    debug_outputs={"outline_steps": "png"},
    config_cls=MeshLayersConfig, run=run,
    description="mesh the fitted garments, keep body < upper < coat and body < pants < skirt, "
                "pose them, tops over bottoms, outlines onto the pixels",
)
