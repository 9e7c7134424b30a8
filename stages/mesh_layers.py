"""Stage ``mesh_layers``: mesh every fitted garment, resolve the layers, pose them.

Per person and garment of ``garment_fits`` (in ``LAYERS`` order, so inner layers come first):

1. ``SMPLicit.mesh_canonical``: the garment's iso-shell in its cluster's canonical pose on
   this person's body, projected onto the learned surface, small components and the
   second sheet of a closed shell dropped (optionally Laplacian-smoothed).
2. Layer resolution in that canonical pose (``smplicit.layers``): the garment is pushed out
   of this person's canonical body to ``clearance_mm``, and out of its inner garment layers
   (a coat out of the upper garment, a skirt out of the pants) to their offset +
   ``clearance_mm``. Done before posing, so the closest-vertex skinning keeps it.
3. ``SMPLicit.pose_mesh``: into the world frame of the ``bodies`` camera.
4. Tops over bottoms, posed (``smplicit.layers``, step 3): over the torso and legs, the pants
   and skirt pulled in under the upper garment and coat, then the upper and the coat pushed
   out over what is left in the way (the coat also over the moved upper). The fit ends a
   top's hem where it sees the bottom; the bottom's waistband runs on unseen under it and
   must not show through.

5. Outlines onto the pixels (``smplicit.outline_refine``, ``outline``): with every person's
   layers in the scene, each garment's visible outline is moved across the view, a few pixels
   at most, onto the outline of its pixels (``GarmentMasks.target_pixels``, the fit's
   targets), the rest of the mesh following smoothly. The codes fit the shapes the model
   knows, on a body a few pixels off; this takes up the last pixels along the outlines.
   ``outline.rounds: 0`` leaves the meshes as the codes give them (and skips step 6).
6. The body inside again: where an outline moved a garment into its (posed) body, the
   vertices are pushed back out to ``clearance_mm`` (``smplicit.layers.push_outside``). A body
   a few pixels off would otherwise show through the garment that now sits on its pixels.

Shoes: the cluster models the left shoe; the right one is its mirror image (``mirror_x`` in
the canonical T-pose, resolved against the body again), both posed and merged into one
``shoes`` layer. A garment whose field never reaches the iso level (or lies below it in the
whole box) gives no mesh: it is skipped and listed under the person's ``empty_layers``.

Inputs: ``bodies`` (json, ``stages.body_refinement``), ``garment_masks`` (npz,
``stages.cloth_segmentation``) and ``person_masks`` (npz, ``stages.person_masks``): step 5's
pixels, ``garment_fits`` (json, ``smplicit-garment-fits/1``: per person ``id`` and
``garments``, each with ``class``, ``cluster``, ``z_cut`` (list or null), ``z_style``,
``loss``, ``iterations``, optionally ``offset``: 3 metres the canonical mesh is moved by
before step 2, ``FitConfig.offset_max``).
Outputs: ``layered_meshes`` (npz, ``stages.mesh_export``: ``p{P}__{L}__v`` float32 world
vertices, ``p{P}__{L}__f`` int32 faces; ``body`` always, the garments that meshed),
``meshes`` (bundle: ``person{P}.glb`` with one named node per layer, ``person{P}_{L}.obj``),
``parameters`` (json, ``smplicit-mesh-parameters/1``: ``camera``, the image's own, and
``working_camera``, the masks' (``cloth_segmentation.max_side``), body model, per person shape,
pose, transl and every garment's z (and offset), meshing settings and weight hashes: what
rebuilds the meshes up to step 5, which needs the masks too; per garment ``outline``:
``smplicit.outline_refine.OutlineStats``; ``empty_layers``); debug ``outline_steps`` (png:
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
import torch

from pipeline import Stage
from smplicit.body import BodyConfig
from smplicit.formats.label_maps import GARMENT_MODELS, GarmentMasks
from smplicit.layers import (
    BOTTOM_LAYERS,
    INNER_LAYERS,
    OVER_LAYERS,
    edge_lengths,
    layer_clearance,
    pull_under_layers,
    push_outside,
    push_over_layers,
    vertex_normals,
)
from smplicit.meshing import MeshResult, laplacian_smooth, mirror_x
from smplicit.model import (
    GarmentCode,
    GarmentMesh,
    GarmentModelConfig,
    SMPLicit,
)
from smplicit.network import DecoderConfig
from smplicit.outline_refine import OutlineConfig, OutlineTarget, refine_outlines
from smplicit.precision import check_dtype_name, resolved_name
from stages.common import PersonBody, garment_model, image_camera, person_bodies
from stages.fit_garments import FITS_FORMAT
from stages.mesh_export import LAYER_CLASS, LAYERS, export_bundle, layered_to_npz

__all__ = ["PARAMETERS_FORMAT", "STAGE", "MeshLayersConfig",
           "PersonLayers", "garment_model", "mesh_person", "run"]

log = logging.getLogger("stages.mesh_layers")

PARAMETERS_FORMAT = "smplicit-mesh-parameters/1"
SPREAD_EDGES = 1.5
"""An inner layer's offsets are spread over this many of its (90th-percentile) edge lengths,
so that body vertices denser than the garment's vertices see it too."""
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
    ``auto`` (bfloat16 where this CPU runs it faster, ``smplicit.precision``), ``float32`` or
    ``bfloat16``. The projection's last step is float32 whatever this says."""
    projection_grad_dtype: str = "auto"
    """Precision of the projection's backward pass (same choices)."""

    def __post_init__(self) -> None:
        for name in ("band_dtype", "projection_grad_dtype"):
            check_dtype_name(getattr(self, name), name)

    def cache_content(self) -> dict[str, str]:
        """What ``auto`` precisions mean on this machine, for the pipeline's cache keys."""
        return {name: resolved_name(getattr(self, name))
                for name in ("band_dtype", "projection_grad_dtype")}


@dataclass
class PersonLayers:
    """One person's meshed layers and what happened to each garment."""

    layers: dict[str, tuple[np.ndarray, np.ndarray]]
    """layer -> (vertices (V, 3) float32 world metres, faces (F, 3) int32); body first."""
    garments: list[dict[str, Any]]
    """Per garment of the fit: class, cluster, z, and the mesh's size or why it is empty."""
    empty_layers: list[str]
    """Garment layers that gave no mesh."""


# -- the model, once per process ---------------------------------------------------------------
# -- validation ----------------------------------------------------------------------------------
def _check_config(cfg: MeshLayersConfig) -> None:
    r = cfg.resolution
    if not (isinstance(r, int) and r >= _COARSE and r % _COARSE == 0
            and (r // _COARSE) & (r // _COARSE - 1) == 0):
        raise ValueError(f"mesh_layers.resolution: expected 32 * 2^k (32, 64, 128, 256...), "
                         f"got {r!r}")
    if not (np.isfinite(cfg.clearance_mm) and cfg.clearance_mm >= 0):
        raise ValueError(f"mesh_layers.clearance_mm: expected >= 0, got {cfg.clearance_mm}")
    if cfg.smooth_iterations < 0:
        raise ValueError(f"mesh_layers.smooth_iterations: expected >= 0, got "
                         f"{cfg.smooth_iterations}")
    try:
        cfg.outline.check()
    except ValueError as exc:
        raise ValueError(f"mesh_layers.{exc}") from None


def _vector(value: Any, length: int, what: str) -> torch.Tensor:
    arr = np.asarray(value, dtype=np.float64) if value is not None else None
    if arr is None or arr.shape != (length,) or not np.all(np.isfinite(arr)):
        got = None if arr is None else arr.shape
        raise ValueError(f"{what}: expected {length} finite numbers, got shape {got}")
    return torch.tensor(arr, dtype=torch.float32)


def _garment_code(garment: dict[str, Any], where: str) -> tuple[str, GarmentCode]:
    """(layer, code) of one ``garment_fits`` garment, checked against its cluster's sizes."""
    layer = garment.get("class")
    if layer not in GARMENT_MODELS:
        raise ValueError(f"{where}: unknown garment class {layer!r}; expected one of "
                         f"{list(GARMENT_MODELS)}")
    cluster = garment.get("cluster", GARMENT_MODELS[layer])
    if cluster != GARMENT_MODELS[layer]:
        raise ValueError(f"{where}: a {layer!r} is fitted with the {GARMENT_MODELS[layer]!r} "
                         f"cluster, got cluster {cluster!r}")
    sizes = DecoderConfig.preset(cluster)
    z_style = _vector(garment.get("z_style"), sizes.n_z_style, f"{where} ({layer}) z_style")
    z_cut = garment.get("z_cut")
    if sizes.n_z_cut == 0:
        if z_cut not in (None, []):
            raise ValueError(f"{where} ({layer}): the {cluster} cluster has no z_cut; got "
                             f"{z_cut!r}")
        z_cut = None
    else:
        z_cut = _vector(z_cut, sizes.n_z_cut, f"{where} ({layer}) z_cut")
    return layer, GarmentCode(cluster, z_cut, z_style, layer)


def _offset(garment: dict[str, Any], where: str) -> np.ndarray | None:
    """The garment's canonical-frame offset (3,) metres, or None (not fitted, or zero)."""
    value = garment.get("offset")
    if value is None:
        return None
    arr = _vector(value, 3, f"{where} offset").numpy()
    return arr if np.any(arr != 0) else None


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


# -- meshing one person --------------------------------------------------------------------------
def _mesh_canonical(model: SMPLicit, code: GarmentCode, shape: torch.Tensor,
                    cfg: MeshLayersConfig) -> tuple[GarmentMesh | None, str]:
    """The canonical mesh, or (None, why) when the field gives no surface."""
    mesh = model.mesh_canonical(code, shape, cfg.resolution, band_dtype=cfg.band_dtype,
                                projection_grad_dtype=cfg.projection_grad_dtype)
    if len(mesh.faces) == 0:  # the field stays above, or below, the iso level in the whole box
        return None, "field does not cross the iso level in the box (no surface)"
    if cfg.smooth_iterations:
        smoothed = laplacian_smooth(mesh.vertices, mesh.faces, cfg.smooth_iterations)
        mesh = GarmentMesh(mesh.cluster, mesh.name, smoothed.astype(np.float32), mesh.faces)
    return mesh, ""


def _spread(vertices: np.ndarray, faces: np.ndarray) -> float:
    """``layer_offsets`` spread of a layer mesh: ``SPREAD_EDGES`` of its 90th-percentile edge."""
    return SPREAD_EDGES * float(np.percentile(edge_lengths(vertices, faces), 90))


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    starts = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    return (np.concatenate([v for v, _ in parts]).astype(np.float32),
            np.concatenate([f + s for (_, f), s in zip(parts, starts)]).astype(np.int32))


def mesh_person(model: SMPLicit, person: PersonBody, garments: list[dict[str, Any]],
                cfg: MeshLayersConfig) -> PersonLayers:
    """Mesh, resolve and pose one person's garments (see the module doc)."""
    body = model.body
    faces = body.faces.numpy().astype(np.int32)
    layers = {"body": (person.posed.vertices[0].numpy().astype(np.float32), faces)}
    where = f"garment_fits person {person.id}"
    codes: dict[str, tuple[GarmentCode, dict[str, Any]]] = {}
    for i, garment in enumerate(garments):
        layer, code = _garment_code(garment, f"{where} garment {i}")
        if layer in codes:
            raise ValueError(f"{where}: two garments of class {layer!r}")
        codes[layer] = (code, garment)
    canonical: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # pose kind -> body (V,3), normals
    resolved: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # layer -> canonical (V,3), (F,3)
    clearance = cfg.clearance_mm / 1000.0
    records, empty = [], []
    for layer in [la for la in LAYERS if la in codes]:
        code, garment = codes[layer]
        spec = model.spec(code.cluster)
        record = {"class": layer, "cluster": code.cluster,
                  "z_cut": None if code.z_cut is None else [float(x) for x in garment["z_cut"]],
                  "z_style": [float(x) for x in garment["z_style"]],
                  "canonical_pose": spec.canonical_pose, "iso_mm": spec.iso_mm}
        offset = _offset(garment, f"{where} ({layer})")
        if offset is not None:
            record["offset"] = [float(x) for x in offset]
        records.append(record)
        t0 = time.perf_counter()
        mesh, why = _mesh_canonical(model, code, person.shape, cfg)
        t_mesh = time.perf_counter() - t0
        if mesh is None:
            record.update(empty=True, reason=why)
            empty.append(layer)
            log.info("person %d %s: empty (%s), %.2f s", person.id, layer, why, t_mesh)
            continue
        if offset is not None:  # where the fit moved it (``FitConfig.offset_max``)
            mesh = GarmentMesh(mesh.cluster, mesh.name,
                               (mesh.vertices + offset).astype(np.float32), mesh.faces)
        if spec.canonical_pose not in canonical:
            with torch.no_grad():
                verts = body.canonical(person.shape, spec.canonical_pose).vertices[0].numpy()
            canonical[spec.canonical_pose] = (verts, vertex_normals(verts, faces))
        body_v, body_n = canonical[spec.canonical_pose]
        inner = [resolved[la] for la in INNER_LAYERS[layer] if la in resolved]
        target = layer_clearance(body_v, body_n, [v for v, _ in inner], clearance,
                                 [_spread(v, f) for v, f in inner])
        verts = push_outside(mesh.vertices, body_v, body_n, target)
        resolved[layer] = (verts, mesh.faces)
        parts = [(verts, mesh.faces)]
        if code.cluster == "shoes":  # the right shoe: the left one mirrored
            right = mirror_x(MeshResult(verts, mesh.faces))
            parts.append((push_outside(right.vertices, body_v, body_n, clearance), right.faces))
        posed = [model.pose_mesh(GarmentMesh(code.cluster, layer, v, f), person.shape,
                                 person.pose, person.transl) for v, f in parts]
        layers[layer] = _merge([(p.vertices, p.faces) for p in posed])
        moved = int(np.any(verts != mesh.vertices, axis=1).sum())
        record.update(empty=False, reason=None, vertices=len(layers[layer][0]),
                      faces=len(layers[layer][1]), pushed_vertices=moved)
        log.info("person %d %s: %d vertices (%d pushed out), meshing %.2f s, total %.2f s",
                 person.id, layer, len(verts), moved, t_mesh, time.perf_counter() - t0)
    _tops_over_bottoms(body, layers, records, clearance)
    return PersonLayers(layers, records, empty)


def _tops_over_bottoms(body, layers: dict[str, tuple[np.ndarray, np.ndarray]],
                       records: list[dict[str, Any]], clearance: float) -> None:
    """Step 4 of the module doc, in place on the posed ``layers``."""
    tops = [la for la in OVER_LAYERS if la in layers]
    if not tops or not any(la in layers for la in BOTTOM_LAYERS):
        return
    body_v, faces = layers["body"]
    body_n = vertex_normals(body_v, faces)
    region = body.region_mask(("torso", "legs")).numpy()
    # First the bottoms in, under the tops: their waistband there is unseen, the tops' outline
    # is fitted. Then the tops out over what could not go in (a skirt stays outside pants).
    top_layers = [layers[la] for la in tops]
    top_spreads = [_spread(*la) for la in top_layers]
    for bottom in BOTTOM_LAYERS:
        if bottom not in layers:
            continue
        under = [layers[la] for la in INNER_LAYERS[bottom] if la in layers]
        floor = layer_clearance(body_v[region], body_n[region], [v for v, _ in under], clearance,
                                [_spread(*la) for la in under])
        verts, faces_b = layers[bottom]
        pulled = pull_under_layers(verts, body_v, body_n, region, [v for v, _ in top_layers],
                                   clearance, floor, top_spreads)
        layers[bottom] = (pulled, faces_b)
        count = int(np.any(pulled != verts, axis=1).sum())
        next(r for r in records if r["class"] == bottom)["pulled_under_tops"] = count
        log.info("posed %s: %d vertices pulled in under %s", bottom, count, tops)
    shifted: dict[str, np.ndarray] = {}  # layer -> (V,) bool, vertices moved here
    for layer in tops:  # upper before coat: the coat goes over the moved upper
        inner = [la for la in OVER_LAYERS[layer] if la in layers]
        spreads = [_spread(*layers[la]) for la in inner]
        # A layer resolved against this one in the canonical pose counts only where it moved.
        points = [layers[la][0][shifted.get(la, slice(0))] if la in INNER_LAYERS[layer]
                  else layers[la][0] for la in inner]
        verts, faces_l = layers[layer]
        moved = push_over_layers(verts, body_v, body_n, region, points, clearance, spreads)
        layers[layer] = (moved.astype(np.float32), faces_l)
        shifted[layer] = np.any(moved != verts, axis=1)
        count = int(shifted[layer].sum())
        next(r for r in records if r["class"] == layer)["pushed_over_bottoms"] = count
        log.info("posed %s: %d vertices moved over %s", layer, count,
                 [la for la in OVER_LAYERS[layer] if la in layers])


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
        for layer, mesh in layered[person].items():
            target = None
            garment = LAYER_CLASS.get(layer)
            if garment in masks.classes and person in ids:
                target = OutlineTarget(*masks.target_pixels(garment, owned, ids.index(person)))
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


def _body_inside_again(layers: dict[str, tuple[np.ndarray, np.ndarray]],
                       records: list[dict[str, Any]], clearance: float) -> None:
    """Step 6 of the module doc, in place on one person's posed ``layers``."""
    body_v, faces = layers["body"]
    body_n = vertex_normals(body_v, faces)
    for layer, (verts, faces_l) in list(layers.items()):
        if layer == "body":
            continue
        pushed = push_outside(verts, body_v, body_n, clearance)
        layers[layer] = (pushed.astype(np.float32), faces_l)
        record = next((r for r in records if r["class"] == layer), None)
        if record is not None and "outline" in record:
            record["outline"]["pushed_out_of_body"] = int(np.any(pushed != verts, axis=1).sum())


# -- the stage -----------------------------------------------------------------------------------
def run(inputs: dict[str, Any], cfg: MeshLayersConfig) -> dict[str, Any]:
    """inputs: ``bodies``, ``garment_masks``, ``person_masks``, ``garment_fits``; see the
    module doc."""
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
    layered, people_out = {}, []
    for person in people:
        result = mesh_person(model, person, fits.get(person.id, []), cfg)
        layered[person.id] = result.layers
        entry = entries[person.id]
        people_out.append({
            "id": person.id, "body_model": body.name, "shape": entry["shape"],
            "pose": entry["pose"], "transl": entry["transl"], "garments": result.garments,
            "layers": list(result.layers), "empty_layers": result.empty_layers})
    picture = np.full((camera.height, camera.width, 3), 255, np.uint8)
    if cfg.outline.rounds > 0:
        picture = _outlines(layered, people_out, inputs, masks, camera, cfg.outline)
        for person in people_out:
            _body_inside_again(layered[person["id"]], person["garments"],
                               cfg.clearance_mm / 1000.0)
    used = sorted({g["cluster"] for p in people_out for g in p["garments"]})
    parameters = {
        "format": PARAMETERS_FORMAT, "image": bodies.get("image"),
        "camera": image_cam.to_dict(), "working_camera": camera.to_dict(),
        "body_model": body.name, "body": asdict(cfg.body),
        "meshing": {"resolution": cfg.resolution, "clearance_mm": cfg.clearance_mm,
                    "smooth_iterations": cfg.smooth_iterations, "outline": asdict(cfg.outline),
                    "precision": cfg.cache_content(),
                    "garments": asdict(cfg.garments)},
        "weights_sha256": {c: hashes.get(c) for c in used},
        "people": people_out,
        "empty_layers": [{"person": p["id"], "layer": la} for p in people_out
                         for la in p["empty_layers"]],
    }
    return {"layered_meshes": layered_to_npz(layered), "meshes": export_bundle(layered),
            "parameters": parameters, "outline_steps": picture}


STAGE = Stage(
    # 2: one sheet per closed shell; 3: bfloat16 band; 4: band_dilate, bfloat16 first step;
    # 5: tops over bottoms; 6: outlines onto the pixels; 7: then the body inside again;
    # 8: precision per machine (recorded in parameters); 9: tracked band, shell projection
    name="mesh_layers", version="9",
    inputs=("bodies", "garment_masks", "person_masks", "garment_fits"),
    outputs={"layered_meshes": "npz", "meshes": "bundle", "parameters": "json"},
    debug_outputs={"outline_steps": "png"},
    config_cls=MeshLayersConfig, run=run,
    description="mesh the fitted garments, keep body < upper < coat and body < pants < skirt, "
                "pose them, tops over bottoms, outlines onto the pixels",
)
