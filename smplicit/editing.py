"""Edit a reconstruction without refitting: remove, add or swap garments, move a garment along
a named latent direction, change a person's body shape, re-pose a person.

A reconstruction is what the meshing stage wrote for one image (``mesh_layers/parameters.json``
with every person's body and garment codes, ``mesh_layers/layered_meshes.npz`` with their posed
layers, ``smplicit.layered``). Edits work on an ``EditScene`` loaded from it and change only
what they name:

- ``remove_garment``: the layer goes; every other vertex stays as it was.
- ``put_garment`` (add, or swap for a prototype or another person's garment): the new
  garment is meshed from its code on this person's body (``smplicit.dressing``), then fitted
  among the layers already there in the posed frame: pushed out of the body and of its inner
  layers, over the bottoms if it is a top, pulled in under the layers that lie over it. The
  other layers are not touched.
- ``move_garment``: a new code along a named direction (``latent_direction``), then as a swap.
- ``reshape_person``: each garment vertex moves with the body surface under it, then the
  layers are laid inner to outer and out of the new body (shape, vertices and colours
  kept); or, with ``remesh``, the garments are meshed again from their codes on the new body
  (SMPLicit's garments are conditioned on the body shape) and layered as the pipeline does.
- ``repose_person``: no meshing; every layer is skinned from its bind pose as the GLB skins
  it, keeping its shape, vertices and colours, then laid among the others, inner to outer,
  and out of the new body.

Named directions come from the cut encoder (``smplicit.cut_encoder``), the paper's map from
the body occlusion image U to z_cut: ``E(U(f = max)) - E(U(f = min))`` for the garment
parameter f a direction names (``NAMED_DIRECTIONS``), on the prototype nearest the code. An
amount of 1 moves z_cut by the code change of f's whole range.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from smplicit.body import BodyConfig, BodyModel, build_body_model
from smplicit.camera import Camera
from smplicit.clusters import GARMENT_MODELS
from smplicit.dressing import (
    DressConfig,
    PersonBody,
    body_inside_again,
    code_record,
    garment_code,
    layer_spread,
    mesh_person,
)
from smplicit.fileio import write_artifact
from smplicit.layered import colors_from_npz, layered_from_npz, layered_to_npz
from smplicit.layers import (
    BOTTOM_LAYERS,
    INNER_LAYERS,
    LAYERS,
    OVER_LAYERS,
    layer_clearance,
    pull_under_layers,
    push_outside,
    push_over_layers,
    vertex_normals,
)
from smplicit.model import GarmentCode, GarmentModelConfig, SMPLicit, build_garment_model

__all__ = ["NAMED_DIRECTIONS", "EditPerson", "EditScene", "latent_direction", "load_reconstruction",
           "move_garment", "put_garment", "remove_garment", "repose_person", "reshape_person"]

log = logging.getLogger("smplicit.editing")

PARAMETERS_FORMAT = "smplicit-mesh-parameters/1"
SURFACE_NEIGHBOURS = 8
"""Body vertices whose displacement a garment vertex follows when the body changes shape."""
NAMED_DIRECTIONS: dict[str, dict[str, str]] = {
    "upper": {"sleeve-length": "sleeve_length", "length": "torso_length",
              "neckline": "neckline_depth", "looseness": "looseness"},
    "pants": {"length": "length", "looseness": "looseness"},
    "skirt": {"length": "length", "flare": "flare"},
    "hair": {"length": "length", "volume": "volume"},
}
"""Cluster -> direction name -> the garment parameter (``smplicit.synth.garment_params``) it
changes. Shoes have no z_cut, so no direction."""


@dataclass
class EditPerson:
    """One person of a reconstruction."""

    id: int
    shape: torch.Tensor
    """(1, S) body shape parameters."""
    pose: torch.Tensor
    """(1, 24, 3) axis-angle, SMPL joint layout."""
    transl: torch.Tensor
    """(1, 3) metres."""
    garments: dict[str, dict[str, Any]]
    """layer -> garment record (``class``, ``cluster``, ``z_cut``, ``z_style``, ``offset``)."""
    layers: dict[str, tuple[np.ndarray, np.ndarray]]
    """layer -> posed (vertices (V, 3) float32 world metres, faces (F, 3) int32); ``body``
    included."""
    colors: dict[str, np.ndarray] = field(default_factory=dict)
    """layer -> (V, 3) uint8 sRGB vertex colours, where the reconstruction has them; a
    garment that replaces another takes its colours (nearest vertex)."""
    bind: dict[str, tuple[np.ndarray, str]] = field(default_factory=dict)
    """Garment layer -> (canonical vertices, pose kind) of the layers meshed since loading
    (``PersonLayers.canonical``); layers read back from disk are known posed only."""


@dataclass
class EditScene:
    """A reconstruction being edited: its people and the settings it was meshed with."""

    parameters: dict[str, Any]
    """The ``parameters`` json it was loaded from (camera, body model, meshing settings)."""
    people: dict[int, EditPerson]
    dress: DressConfig
    body_config: BodyConfig
    garment_config: GarmentModelConfig
    history: list[dict[str, Any]] = field(default_factory=list)
    """The edits applied so far, oldest first (earlier edit runs included)."""

    @property
    def camera(self) -> Camera:
        return Camera.from_dict(self.parameters["camera"])

    def person(self, pid: int) -> EditPerson:
        if pid not in self.people:
            raise ValueError(f"no person {pid} in this reconstruction; people: "
                             f"{sorted(self.people)}")
        return self.people[pid]


# -- loading -----------------------------------------------------------------------------------
def _meshing_folder(folder: Path) -> Path:
    for candidate in (folder / "mesh_layers", folder):
        if (candidate / "parameters.json").is_file():
            return candidate
    raise FileNotFoundError(f"{folder}: not a reconstruction (no mesh_layers/parameters.json; "
                            "give an image's output folder of the pipeline or of smplicit.edit)")


def _tensor(value: Any, shape: tuple[int, ...], where: str) -> torch.Tensor:
    arr = np.asarray(value, dtype=np.float64)
    if arr.size != int(np.prod(shape)) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: expected {int(np.prod(shape))} finite numbers, got shape "
                         f"{arr.shape}")
    return torch.tensor(arr.reshape(shape), dtype=torch.float32)


def load_reconstruction(folder: str | Path) -> EditScene:
    """The reconstruction in ``folder`` (an image's output folder, or its ``mesh_layers``)."""
    where = _meshing_folder(Path(folder))
    path = where / "parameters.json"
    params = json.loads(path.read_text())
    if params.get("format") != PARAMETERS_FORMAT:
        raise ValueError(f"{path}: expected format {PARAMETERS_FORMAT!r}, got "
                         f"{params.get('format')!r}")
    with np.load(where / "layered_meshes.npz") as data:
        arrays = {k: data[k] for k in data.files}
    layered, colors = layered_from_npz(arrays), colors_from_npz(arrays)
    meshing = params.get("meshing", {})
    precision = meshing.get("precision", {})
    dress = DressConfig(int(meshing.get("resolution", 128)),
                        float(meshing.get("clearance_mm", 3.0)),
                        int(meshing.get("smooth_iterations", 0)),
                        precision.get("band_dtype", "auto"),
                        precision.get("projection_grad_dtype", "auto"))
    people = {}
    for entry in params.get("people", []):
        pid = int(entry["id"])
        at = f"{path} person {pid}"
        shape = _tensor(entry["shape"], (1, len(entry["shape"])), f"{at} shape")
        garments = {g["class"]: {k: g.get(k) for k in ("class", "cluster", "z_cut", "z_style",
                                                       "offset")}
                    for g in entry.get("garments", []) if not g.get("empty")}
        layers = layered.get(pid, {})
        if "body" not in layers:
            raise ValueError(f"{where / 'layered_meshes.npz'}: no body layer for person {pid}")
        people[pid] = EditPerson(pid, shape, _tensor(entry["pose"], (1, 24, 3), f"{at} pose"),
                                 _tensor(entry["transl"], (1, 3), f"{at} transl"),
                                 {la: g for la, g in garments.items() if la in layers},
                                 in_layer_order(layers), dict(colors.get(pid, {})))
    return EditScene(params, people, dress, BodyConfig(**params.get("body", {})),
                     GarmentModelConfig(**meshing.get("garments", {})),
                     list(params.get("edits", [])))


NewPerson = tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, GarmentCode]]
"""shape (1, S), pose (1, 24, 3), transl (1, 3), layer -> code."""


def new_scene(model: SMPLicit, camera: Camera, people: list[NewPerson],
              dress: DressConfig | None = None,
              garment_config: GarmentModelConfig | None = None) -> EditScene:
    """A reconstruction made from codes rather than a fit: people ``(shape (1, S), pose
    (1, 24, 3), transl (1, 3), {layer: code})``, ids from 1, dressed as the pipeline does
    (without its outline step), seen through ``camera``."""
    dress = dress or DressConfig()
    garment_config = garment_config or GarmentModelConfig()
    if model.body.name == "smpl":
        raise ValueError("new_scene: SMPL scenes come from the pipeline (their body config "
                         "names the user's model file)")
    body_config = BodyConfig(model=model.body.name)
    params = {"format": PARAMETERS_FORMAT, "image": None, "camera": camera.to_dict(),
              "working_camera": camera.to_dict(), "body_model": model.body.name,
              "body": asdict(body_config),
              "meshing": {"resolution": dress.resolution, "clearance_mm": dress.clearance_mm,
                          "smooth_iterations": dress.smooth_iterations,
                          "precision": {"band_dtype": dress.band_dtype,
                                        "projection_grad_dtype": dress.projection_grad_dtype},
                          "garments": asdict(garment_config)},
              "people": [], "empty_layers": []}
    scene = EditScene(params, {}, dress, body_config, garment_config)
    for pid, (shape, pose, transl, codes) in enumerate(people, start=1):
        person = EditPerson(pid, shape, pose, transl,
                            {la: code_record(code, la) for la, code in codes.items()}, {})
        _redress(model, scene, person)
        scene.people[pid] = person
    return scene


def scene_model(scene: EditScene) -> SMPLicit:
    """The garment model (and body) the reconstruction was meshed with."""
    return build_garment_model(build_body_model(scene.body_config), scene.garment_config)


def in_layer_order(layers: dict[str, Any]) -> dict[str, Any]:
    """The same dict, its keys in ``LAYERS`` order (inner to outer)."""
    return {la: layers[la] for la in LAYERS if la in layers}


# -- garments ----------------------------------------------------------------------------------
def remove_garment(scene: EditScene, pid: int, layer: str) -> list[str]:
    """Take ``layer`` off person ``pid``. Returns the layers changed."""
    person = scene.person(pid)
    if layer == "body" or layer not in person.layers:
        raise ValueError(f"person {pid} has no garment layer {layer!r}; layers: "
                         f"{[la for la in person.layers if la != 'body']}")
    del person.layers[layer]
    person.garments.pop(layer, None)
    person.bind.pop(layer, None)
    person.colors.pop(layer, None)
    return [layer]


def _posed_person(body: BodyModel, person: EditPerson) -> PersonBody:
    with torch.no_grad():
        posed = body(person.shape, person.pose, person.transl)
    return PersonBody(person.id, person.shape, person.pose, person.transl, posed)


def put_garment(model: SMPLicit, scene: EditScene, pid: int, layer: str,
                record: dict[str, Any]) -> list[str]:
    """Dress person ``pid`` in the garment ``record`` on ``layer`` (added, or replacing the
    garment there); the other layers are not touched. Returns the layers changed."""
    if layer not in GARMENT_MODELS:
        raise ValueError(f"unknown garment layer {layer!r}; layers: {list(GARMENT_MODELS)}")
    if record["cluster"] != GARMENT_MODELS[layer]:
        raise ValueError(f"a {record['cluster']} garment cannot go on the {layer} layer (it "
                         f"takes {GARMENT_MODELS[layer]} garments)")
    person = scene.person(pid)
    record = {**record, "class": layer}
    garment_code(record, f"person {pid} {layer}")  # checked before any meshing
    dressed = mesh_person(model, _posed_person(model.body, person), [record], scene.dress)
    if layer not in dressed.layers:
        raise ValueError(f"person {pid} {layer}: this code gives no surface "
                         f"({dressed.garments[0].get('reason')})")
    verts, faces = dressed.layers[layer]
    others = {la: mesh for la, mesh in person.layers.items() if la != layer}
    others[layer] = (_fit_among(model.body, layer, verts, others,
                                scene.dress.clearance_mm / 1000.0), faces)
    _carry_colors(person, {layer: others[layer][0]})
    person.layers = in_layer_order(others)
    person.garments[layer] = record
    person.bind[layer] = dressed.canonical[layer]
    return [layer]


def _fit_among(body: BodyModel, layer: str, verts: np.ndarray,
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


# -- latent directions ---------------------------------------------------------------------------
def latent_direction(model: SMPLicit, code: GarmentCode, name: str) -> torch.Tensor:
    """(n_z_cut,) z_cut step of direction ``name`` for a code's cluster (module doc)."""
    from smplicit.cut_encoder import OcclusionImager
    from smplicit.synth.garment_params import PROTOTYPES
    from smplicit.synth.garments import make_garment

    names = NAMED_DIRECTIONS.get(code.cluster, {})
    if name not in names:
        raise ValueError(f"the {code.cluster} cluster has no direction {name!r}; directions: "
                         f"{sorted(names) or 'none'}")
    weights = model.cluster(code.cluster)
    if weights.cut_encoder is None or code.z_cut is None:
        raise ValueError(f"{code.cluster}: these weights have no cut encoder, so no named "
                         "directions")
    protos = {n: p for n, p in weights.prototypes.items()
              if n in PROTOTYPES and p.get("z_cut") is not None}
    if not protos:
        raise ValueError(f"{code.cluster}: no prototype to take the direction from")
    nearest = min(protos, key=lambda n: float(torch.linalg.vector_norm(
        torch.tensor(protos[n]["z_cut"]) - code.z_cut)))
    params, param = PROTOTYPES[nearest], names[name]
    lo, hi = type(params).RANGES[param]
    body = model.body
    imager = OcclusionImager(body, model.spec(code.cluster))
    shape = body.default_shape(1)
    occlusion = [imager(make_garment(body, shape, code.cluster,
                                     replace(params, **{param: x})).covered_body_vertices)
                 for x in (lo, hi)]
    with torch.no_grad():
        z = weights.cut_encoder(torch.from_numpy(np.stack(occlusion)))
    return (z[1] - z[0]).float()


def move_garment(model: SMPLicit, scene: EditScene, pid: int, layer: str, name: str,
                 amount: float) -> list[str]:
    """Move the garment on ``layer`` along direction ``name`` by ``amount`` (module doc)."""
    person = scene.person(pid)
    if layer not in person.garments:
        raise ValueError(f"person {pid} has no garment on layer {layer!r}; garments: "
                         f"{sorted(person.garments)}")
    _, code = garment_code(person.garments[layer], f"person {pid} {layer}")
    step = latent_direction(model, code, name)
    moved = GarmentCode(code.cluster, code.z_cut + float(amount) * step, code.z_style, layer)
    record = {**code_record(moved, layer), "offset": person.garments[layer].get("offset")}
    return put_garment(model, scene, pid, layer, record)


# -- the body ------------------------------------------------------------------------------------
def _carry_colors(person: EditPerson, new: dict[str, np.ndarray]) -> None:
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


def _redress(model: SMPLicit, scene: EditScene, person: EditPerson) -> list[str]:
    """Mesh and layer the person's garments again on their (new) body."""
    dressed = mesh_person(model, _posed_person(model.body, person),
                          list(person.garments.values()), scene.dress)
    body_inside_again(dressed.layers, dressed.garments, scene.dress.clearance_mm / 1000.0)
    for record in dressed.garments:
        if record.get("empty"):
            log.warning("person %d %s: no surface on the new body (%s)", person.id,
                        record["class"], record.get("reason"))
            person.garments.pop(record["class"], None)
    _carry_colors(person, {la: v for la, (v, _) in dressed.layers.items()})
    person.layers = dict(dressed.layers)
    person.bind = dict(dressed.canonical)
    return list(person.layers)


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
        return _redress(model, scene, person)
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
        layers[layer] = (_fit_among(model.body, layer, follow.astype(np.float32), layers,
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
        layers[layer] = (_fit_among(model.body, layer, verts, layers, clearance),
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


# -- checks and saving -------------------------------------------------------------------------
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


def scene_parameters(scene: EditScene) -> dict[str, Any]:
    """The ``parameters`` json of the edited scene (the loaded one with the people replaced
    and the edits listed), so that the result can be edited again."""
    params = json.loads(json.dumps(scene.parameters))
    entries = {int(p["id"]): p for p in params.get("people", [])}
    people = []
    for pid, person in sorted(scene.people.items()):
        entry = entries.get(pid, {"id": pid})
        old = {g["class"]: g for g in entry.get("garments", [])}
        garments = []
        for layer, record in person.garments.items():
            verts, faces = person.layers[layer]
            kept = old.get(layer, {}) if record == {k: old.get(layer, {}).get(k)
                                                    for k in record} else {}
            garments.append({**kept, **record, "empty": False, "vertices": len(verts),
                             "faces": len(faces)})
        entry.update(shape=person.shape[0].tolist(), pose=person.pose[0].tolist(),
                     transl=person.transl[0].tolist(), garments=garments,
                     layers=list(person.layers), empty_layers=[])
        people.append(entry)
    params["people"] = people
    params["empty_layers"] = []
    params["edits"] = scene.history
    return params


def save_reconstruction(scene: EditScene, folder: str | Path) -> list[Path]:
    """Write ``folder/mesh_layers/{parameters.json, layered_meshes.npz}``: what
    ``load_reconstruction`` reads. Returns the paths written."""
    where = Path(folder) / "mesh_layers"
    paths = [where / "layered_meshes.npz", where / "parameters.json"]
    write_artifact(paths[0], "npz",
                   layered_to_npz({pid: p.layers for pid, p in scene.people.items()},
                                  {pid: p.colors for pid, p in scene.people.items()}))
    write_artifact(paths[1], "json", scene_parameters(scene))
    return paths
