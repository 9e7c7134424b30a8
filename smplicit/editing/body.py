"""Body edits: a new shape (garments follow the body surface, or are meshed again) or a new
pose (every layer skinned from its bind pose as the GLB skins it)."""

from __future__ import annotations

import numpy as np
import torch

from smplicit.core.clusters import GARMENT_MODELS
from smplicit.core.model import SMPLicit
from smplicit.editing.layering import fit_among, redress
from smplicit.editing.scene import EditPerson, EditScene
from smplicit.geometry.layers import LAYERS

SURFACE_NEIGHBOURS = 8
"""Body vertices whose displacement a garment vertex follows when the body changes shape."""



def reshape_person(model: SMPLicit, scene: EditScene, pid: int, shape: torch.Tensor,
                   remesh: bool = False) -> list[str]:
    """New body shape (1, S) for person ``pid``; the garments follow. Returns the layers.

    Default: each garment vertex moves with the body surface under it (the inverse-distance
    blend of its ``SURFACE_NEIGHBOURS`` nearest body vertices' displacements), keeping the
    fitted shape, vertices and colours, then is laid among the others and out of the body.
    ``remesh``: the garments are meshed again from their codes on the new body instead
    (SMPLicit's own conditioning on the body; the outline step's detail is not kept)."""
    from scipy.spatial import cKDTree

    person = scene.person(pid)
    shape = model.body.check_shape(shape.reshape(1, -1).float())
    if remesh:
        person.shape = shape
        return redress(model, scene, person)
    old_body = person.layers["body"][0]
    with torch.no_grad():
        new_body = model.body(shape, person.pose, person.transl).vertices[0].numpy()
    moved = (new_body - old_body).astype(np.float64)  # (M, 3)
    tree = cKDTree(old_body)
    layers = {"body": (new_body.astype(np.float32), person.layers["body"][1])}
    clearance = scene.dress.clearance_mm / 1000.0
    for layer in [la for la in LAYERS if la in person.layers and la != "body"]:
        verts, faces = person.layers[layer]
        dist, index = tree.query(verts, k=SURFACE_NEIGHBOURS, workers=-1)
        weight = 1.0 / np.maximum(dist, 1e-6)
        weight /= weight.sum(1, keepdims=True)
        follow = verts + np.einsum("vk,vkc->vc", weight, moved[index])
        layers[layer] = (fit_among(model.body, layer, follow.astype(np.float32), layers,
                                    clearance), faces)
    person.shape, person.layers = shape, layers
    return list(layers)


def repose_person(model: SMPLicit, scene: EditScene, pid: int,
                  pose: torch.Tensor) -> list[str]:
    """New pose for person ``pid``: joints 1-23 of ``pose`` (1, 24, 3); the person keeps their
    own global orientation and translation (where they stand and face in the image).

    The garments are not meshed again: each layer is skinned from its bind pose as the GLB
    skins it (``smplicit.gltf.skinned_vertices``), so it keeps its fitted shape, vertices and
    colours, then laid among the others inner to outer and out of the new body."""
    from smplicit.gltf import joint_globals, skinned_vertices

    person = scene.person(pid)
    pose = pose.reshape(1, 24, 3).float().clone()
    pose[:, 0] = person.pose[:, 0]
    skin = person_skin(model, person)
    with torch.no_grad():
        rest = model.body(person.shape)
        target = model.body(person.shape, pose, person.transl)
    placed = joint_globals(target.transforms[0], rest.joints[0])
    layers = {"body": (target.vertices[0].numpy().astype(np.float32),
                       model.body.faces.numpy().astype(np.int32))}
    clearance = scene.dress.clearance_mm / 1000.0
    for layer in [la for la in LAYERS if la in person.layers and la != "body"]:
        verts = skinned_vertices(skin, layer, placed)
        layers[layer] = (fit_among(model.body, layer, verts, layers, clearance),
                         person.layers[layer][1])
    person.pose, person.layers = pose, layers
    return list(layers)


def person_skin(model: SMPLicit, person: EditPerson, influences: int = 8):
    """``smplicit.gltf.SkinData`` of a person's layers as they are now (posed meshes carried
    exactly; the layers meshed since loading bound to their canonical meshes)."""
    from smplicit.gltf import skin_for_layers

    bind = {la: person.bind.get(la, (None, model.spec(GARMENT_MODELS[la]).canonical_pose))
            for la in person.layers if la != "body"}
    return skin_for_layers(model.body, person.shape, person.pose, person.transl, bind,
                           influences, posed={la: v for la, (v, _) in person.layers.items()})

