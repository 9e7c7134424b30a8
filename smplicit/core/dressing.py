"""Dress a posed person in fitted garments: mesh each code, resolve the layers, pose them.

The library half of the pipeline's meshing stage (``stages.mesh_layers`` adds the outline
step, which needs the image's masks). Per person and garment, in ``LAYERS`` order (inner
layers first):

1. ``SMPLicit.mesh_canonical``: the garment's iso-shell in its cluster's canonical pose on this
   person's body, projected onto the learned surface (optionally Laplacian-smoothed), then
   moved by the fit's ``offset`` if it has one.
2. Layer resolution in that canonical pose (``smplicit.geometry.layers``): out of the canonical body
   to ``clearance_mm``, and out of its inner garment layers to their offset + ``clearance_mm``.
   Done before posing, so that the closest-vertex skinning keeps it.
3. ``SMPLicit.pose_mesh``: into the world frame. Shoes: the cluster models the left shoe, the
   right one is its mirror image; both are merged into one ``shoes`` layer.
4. Tops over bottoms, posed (``tops_over_bottoms``): the pants and skirt pulled in under the
   upper garment and coat, then the tops pushed out over what is left in the way.

A garment record is a ``garment_fits`` garment: ``class``, ``cluster``, ``z_cut`` (list or
null), ``z_style`` and optionally ``offset`` (3 metres, canonical frame).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from smplicit.body import BodyOutput
from smplicit.core.clusters import GARMENT_MODELS
from smplicit.core.meshing import MeshResult, laplacian_smooth, mirror_x
from smplicit.core.model import CanonicalMeshing, GarmentCode, GarmentMesh, SMPLicit
from smplicit.core.network import DecoderConfig
from smplicit.core.precision import resolved_name
from smplicit.geometry.layers import (
    BOTTOM_LAYERS,
    INNER_LAYERS,
    LAYERS,
    OVER_LAYERS,
    edge_lengths,
    layer_clearance,
    pull_under_layers,
    push_outside,
    push_over_layers,
    vertex_normals,
)

__all__ = ["SPREAD_EDGES", "DressConfig", "PersonBody", "PersonLayers", "body_inside_again",
           "code_record", "garment_code", "garment_offset", "layer_spread", "mesh_person",
           "tops_over_bottoms"]

log = logging.getLogger("smplicit.core.dressing")

SPREAD_EDGES = 1.5
"""An inner layer's offsets are spread over this many of its (90th-percentile) edge lengths,
so that body vertices denser than the garment's vertices see it too."""


@dataclass(frozen=True)
class DressConfig:
    """How garments are meshed and layered (the pipeline's ``mesh_layers`` settings)."""

    resolution: int = 128
    """Cells per axis of each garment's meshing grid (32 * 2^k)."""
    clearance_mm: float = 3.0
    """Gap kept between the body and every garment, and between stacked garments, mm."""
    smooth_iterations: int = 0
    """Laplacian smoothing steps on each canonical garment mesh before layer resolution."""
    band_dtype: str = "auto"
    """Precision of the meshing's narrow-band evaluation (``smplicit.core.precision``)."""
    projection_grad_dtype: str = "auto"
    """Precision of the surface projection's backward pass."""

    def precision_record(self) -> dict[str, dict[str, str]]:
        """``parameters.json``'s precision entries: the knobs as configured (what an edit
        meshes with, so ``auto`` means the editing machine's pick, not the fitting one's), and
        what they resolved to where this mesh was made."""
        knobs = {"band_dtype": self.band_dtype, "projection_grad_dtype": self.projection_grad_dtype}
        return {"precision": knobs,
                "precision_resolved": {k: resolved_name(v) for k, v in knobs.items()}}


@dataclass
class PersonBody:
    """One person: parameters and posed body."""

    id: int
    shape: torch.Tensor  # (1, S)
    pose: torch.Tensor  # (1, 24, 3)
    transl: torch.Tensor  # (1, 3)
    posed: BodyOutput


@dataclass
class PersonLayers:
    """One person's meshed layers and what happened to each garment."""

    layers: dict[str, tuple[np.ndarray, np.ndarray]]
    """layer -> (vertices (V, 3) float32 world metres, faces (F, 3) int32); body first."""
    garments: list[dict[str, Any]]
    """Per garment of the fit: class, cluster, z, and the mesh's size or why it is empty."""
    empty_layers: list[str]
    """Garment layers that gave no mesh."""
    canonical: dict[str, tuple[np.ndarray, str]] = field(default_factory=dict)
    """Garment layer -> (its vertices (V, 3) float32 before posing, in the same order as the
    posed ones, canonical frame; the canonical pose ``"t"`` | ``"a"``): what a skinned export
    binds to (``smplicit.gltf.skin_for_layers``)."""



def _vector(value: Any, length: int, what: str) -> torch.Tensor:
    arr = np.asarray(value, dtype=np.float64) if value is not None else None
    if arr is None or arr.shape != (length,) or not np.all(np.isfinite(arr)):
        got = None if arr is None else arr.shape
        raise ValueError(f"{what}: expected {length} finite numbers, got shape {got}")
    return torch.tensor(arr, dtype=torch.float32)


def garment_code(garment: dict[str, Any], where: str) -> tuple[str, GarmentCode]:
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


def garment_offset(garment: dict[str, Any], where: str) -> np.ndarray | None:
    """The garment's canonical-frame offset (3,) metres, or None (not fitted, or zero)."""
    value = garment.get("offset")
    if value is None:
        return None
    arr = _vector(value, 3, f"{where} offset").numpy()
    return arr if np.any(arr != 0) else None




def _mesh_canonical(model: SMPLicit, code: GarmentCode, shape: torch.Tensor,
                    cfg: DressConfig) -> tuple[GarmentMesh | None, str]:
    """The canonical mesh, or (None, why) when the field gives no surface."""
    mesh = model.mesh_canonical(code, shape, cfg.resolution, CanonicalMeshing(
        band_dtype=cfg.band_dtype, projection_grad_dtype=cfg.projection_grad_dtype))
    if len(mesh.faces) == 0:  # the field stays above, or below, the iso level in the whole box
        return None, "field does not cross the iso level in the box (no surface)"
    if cfg.smooth_iterations:
        smoothed = laplacian_smooth(mesh.vertices, mesh.faces, cfg.smooth_iterations)
        mesh = GarmentMesh(mesh.cluster, mesh.name, smoothed.astype(np.float32), mesh.faces)
    return mesh, ""


def layer_spread(vertices: np.ndarray, faces: np.ndarray) -> float:
    """``layer_offsets`` spread of a layer mesh: ``SPREAD_EDGES`` of its 90th-percentile edge."""
    return SPREAD_EDGES * float(np.percentile(edge_lengths(vertices, faces), 90))


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    starts = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    return (np.concatenate([v for v, _ in parts]).astype(np.float32),
            np.concatenate([f + s for (_, f), s in zip(parts, starts)]).astype(np.int32))


def mesh_person(model: SMPLicit, person: PersonBody, garments: list[dict[str, Any]],
                cfg: DressConfig) -> PersonLayers:
    """Mesh, resolve and pose one person's garments (see the module doc)."""
    body = model.body
    faces = body.faces.numpy().astype(np.int32)
    layers = {"body": (person.posed.vertices[0].numpy().astype(np.float32), faces)}
    where = f"garment_fits person {person.id}"
    codes: dict[str, tuple[GarmentCode, dict[str, Any]]] = {}
    for i, garment in enumerate(garments):
        layer, code = garment_code(garment, f"{where} garment {i}")
        if layer in codes:
            raise ValueError(f"{where}: two garments of class {layer!r}")
        codes[layer] = (code, garment)
    canonical: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # pose kind -> body (V,3), normals
    resolved: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # layer -> canonical (V,3), (F,3)
    clearance = cfg.clearance_mm / 1000.0
    records, empty = [], []
    bind: dict[str, tuple[np.ndarray, str]] = {}
    for layer in [la for la in LAYERS if la in codes]:
        code, garment = codes[layer]
        spec = model.spec(code.cluster)
        record = {"class": layer, "cluster": code.cluster,
                  "z_cut": None if code.z_cut is None else [float(x) for x in garment["z_cut"]],
                  "z_style": [float(x) for x in garment["z_style"]],
                  "canonical_pose": spec.canonical_pose, "iso_mm": spec.iso_mm}
        offset = garment_offset(garment, f"{where} ({layer})")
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
                                 [layer_spread(v, f) for v, f in inner])
        verts = push_outside(mesh.vertices, body_v, body_n, target)
        resolved[layer] = (verts, mesh.faces)
        parts = [(verts, mesh.faces)]
        if code.cluster == "shoes":  # the right shoe: the left one mirrored
            right = mirror_x(MeshResult(verts, mesh.faces))
            parts.append((push_outside(right.vertices, body_v, body_n, clearance), right.faces))
        posed = [model.pose_mesh(GarmentMesh(code.cluster, layer, v, f), person.shape,
                                 person.pose, person.transl) for v, f in parts]
        layers[layer] = _merge([(p.vertices, p.faces) for p in posed])
        bind[layer] = (_merge(parts)[0], spec.canonical_pose)
        moved = int(np.any(verts != mesh.vertices, axis=1).sum())
        record.update(empty=False, reason=None, vertices=len(layers[layer][0]),
                      faces=len(layers[layer][1]), pushed_vertices=moved)
        log.info("person %d %s: %d vertices (%d pushed out), meshing %.2f s, total %.2f s",
                 person.id, layer, len(verts), moved, t_mesh, time.perf_counter() - t0)
    tops_over_bottoms(body, layers, records, clearance)
    return PersonLayers(layers, records, empty, bind)


def tops_over_bottoms(body, layers: dict[str, tuple[np.ndarray, np.ndarray]],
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
    top_spreads = [layer_spread(*la) for la in top_layers]
    for bottom in BOTTOM_LAYERS:
        if bottom not in layers:
            continue
        under = [layers[la] for la in INNER_LAYERS[bottom] if la in layers]
        floor = layer_clearance(body_v[region], body_n[region], [v for v, _ in under], clearance,
                                [layer_spread(*la) for la in under])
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
        spreads = [layer_spread(*layers[la]) for la in inner]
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




def body_inside_again(layers: dict[str, tuple[np.ndarray, np.ndarray]],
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


def code_record(code: GarmentCode, layer: str) -> dict[str, Any]:
    """A garment record of ``layer`` for a code (no offset: that was fitted to one body)."""
    return {"class": layer, "cluster": code.cluster,
            "z_cut": None if code.z_cut is None else [float(x) for x in code.z_cut],
            "z_style": [float(x) for x in code.z_style], "offset": None}
