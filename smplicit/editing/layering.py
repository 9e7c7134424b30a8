"""Placing a person's garment layers among each other and on the body: a garment fitted among
the layers already there, the garments meshed again on a new body, vertex colours carried
over to new meshes, and how deep garments lie inside the body."""

from __future__ import annotations

import logging

import numpy as np
import torch

from smplicit.body import BodyModel
from smplicit.core.dressing import PersonBody, body_inside_again, layer_spread, mesh_person
from smplicit.core.model import SMPLicit
from smplicit.editing.scene import EditPerson, EditScene
from smplicit.geometry.layers import (
    BOTTOM_LAYERS,
    INNER_LAYERS,
    OVER_LAYERS,
    layer_clearance,
    pull_under_layers,
    push_outside,
    push_over_layers,
    vertex_normals,
)

log = logging.getLogger("smplicit.editing")


def posed_person(body: BodyModel, person: EditPerson) -> PersonBody:
    with torch.no_grad():
        posed = body(person.shape, person.pose, person.transl)
    return PersonBody(person.id, person.shape, person.pose, person.transl, posed)


def fit_among(body: BodyModel, layer: str, verts: np.ndarray,
               layers: dict[str, tuple[np.ndarray, np.ndarray]], clearance: float) -> np.ndarray:
    """A posed garment (V, 3) moved among a person's other posed ``layers``: out of the body
    and its inner layers, over the bottoms (a top), in under the layers over it."""
    body_v, body_f = layers["body"]
    body_n = vertex_normals(body_v, body_f)
    everywhere = np.ones(len(body_v), bool)
    torso_legs = body.region_mask(("torso", "legs")).numpy()

    def present(names):
        return [la for la in names if la in layers and la != "body"]

    def meshes(names):
        return [layers[la][0] for la in names], [layer_spread(*layers[la]) for la in names]

    inner, inner_spreads = meshes(present(INNER_LAYERS[layer]))
    target = layer_clearance(body_v, body_n, inner, clearance, inner_spreads)
    verts = push_outside(verts, body_v, body_n, target)
    bottoms = present(la for la in OVER_LAYERS.get(layer, ()) if la not in INNER_LAYERS[layer])
    if bottoms:
        over, over_spreads = meshes(bottoms)
        verts = push_over_layers(verts, body_v, body_n, torso_legs, over, clearance, over_spreads)
    outer_same = present(la for la, ins in INNER_LAYERS.items() if layer in ins)
    if outer_same:
        outer, outer_spreads = meshes(outer_same)
        verts = pull_under_layers(verts, body_v, body_n, everywhere, outer, clearance, target,
                                  outer_spreads)
    tops = present(t for t, unders in OVER_LAYERS.items()
                   if layer in BOTTOM_LAYERS and layer in unders)
    if tops:
        outer, outer_spreads = meshes(tops)
        floor = layer_clearance(body_v[torso_legs], body_n[torso_legs], inner, clearance,
                                inner_spreads)
        verts = pull_under_layers(verts, body_v, body_n, torso_legs, outer, clearance, floor,
                                  outer_spreads)
    return verts.astype(np.float32)


def carry_colors(person: EditPerson, new: dict[str, np.ndarray]) -> None:
    """Vertex colours of layers about to be replaced by ``new`` (layer -> (V, 3) vertices):
    by index where the mesh kept its vertices (a re-posed garment meshes the same), else from
    the nearest old vertex; a layer with no colours before has none after."""
    from scipy.spatial import cKDTree

    for layer, verts in new.items():
        old = person.colors.pop(layer, None)
        if old is None or layer not in person.layers:
            continue
        old_verts = person.layers[layer][0]
        if len(old_verts) == len(verts):
            person.colors[layer] = old
        elif len(old_verts):
            person.colors[layer] = old[cKDTree(old_verts).query(verts, workers=-1)[1]]


def redress(model: SMPLicit, scene: EditScene, person: EditPerson) -> list[str]:
    """Mesh and layer the person's garments again on their (new) body."""
    dressed = mesh_person(model, posed_person(model.body, person),
                          list(person.garments.values()), scene.dress)
    body_inside_again(dressed.layers, dressed.garments, scene.dress.clearance_mm / 1000.0)
    for record in dressed.garments:
        if record.get("empty"):
            log.warning("person %d %s: no surface on the new body (%s)", person.id,
                        record["class"], record.get("reason"))
            person.garments.pop(record["class"], None)
    carry_colors(person, {la: v for la, (v, _) in dressed.layers.items()})
    person.layers = dict(dressed.layers)
    person.bind = dict(dressed.canonical)
    return list(person.layers)


def penetration(person: EditPerson, percentile: float = 99.0) -> dict[str, dict[str, float]]:
    """How deep each garment layer's vertices lie inside the posed body mesh (signed distance
    to the closed body surface, open3d): per layer the fraction inside, the ``percentile``
    and the largest depth, mm."""
    import open3d as o3d

    body_v, body_f = person.layers["body"]
    rays = o3d.t.geometry.RaycastingScene()
    rays.add_triangles(o3d.core.Tensor(body_v.astype(np.float32)),
                       o3d.core.Tensor(body_f.astype(np.uint32)))
    out = {}
    for layer, (verts, _) in person.layers.items():
        if layer == "body" or len(verts) == 0:
            continue
        signed = rays.compute_signed_distance(o3d.core.Tensor(verts.astype(np.float32))).numpy()
        depth = np.maximum(-signed, 0.0) * 1000.0
        out[layer] = {"inside_fraction": round(float((signed < 0).mean()), 5),
                      f"p{percentile:g}_mm": round(float(np.percentile(depth, percentile)), 3),
                      "max_mm": round(float(depth.max()), 3)}
    return out

