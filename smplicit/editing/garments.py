"""Garment edits: remove one, put one on (added, or swapped for another code), move one along
a named latent direction of the cut encoder."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from typing import Any

import numpy as np
import torch

from smplicit.core.clusters import GARMENT_MODELS
from smplicit.core.dressing import code_record, garment_code, mesh_person
from smplicit.core.model import GarmentCode, SMPLicit
from smplicit.editing.layering import carry_colors, fit_among, posed_person
from smplicit.editing.scene import EditScene, in_layer_order
from smplicit.formats.fileio import atomic_write_bytes

NAMED_DIRECTIONS: dict[str, dict[str, str]] = {
    "upper": {"sleeve-length": "sleeve_length", "length": "torso_length",
              "neckline": "neckline_depth", "looseness": "looseness"},
    "pants": {"length": "length", "looseness": "looseness"},
    "skirt": {"length": "length", "flare": "flare"},
    "hair": {"length": "length", "volume": "volume"},
}
"""Cluster -> direction name -> the garment parameter (``smplicit.synth.garment_params``) it
changes. Shoes have no z_cut, so no direction."""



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
    dressed = mesh_person(model, posed_person(model.body, person), [record], scene.dress)
    if layer not in dressed.layers:
        raise ValueError(f"person {pid} {layer}: this code gives no surface "
                         f"({dressed.garments[0].get('reason')})")
    verts, faces = dressed.layers[layer]
    others = {la: mesh for la, mesh in person.layers.items() if la != layer}
    others[layer] = (fit_among(model.body, layer, verts, others,
                                scene.dress.clearance_mm / 1000.0), faces)
    carry_colors(person, {layer: others[layer][0]})
    person.layers = in_layer_order(others)
    person.garments[layer] = record
    person.bind[layer] = dressed.canonical[layer]
    return [layer]


def latent_direction(model: SMPLicit, code: GarmentCode, name: str) -> torch.Tensor:
    """(n_z_cut,) z_cut step of direction ``name`` for a code's cluster (module doc)."""
    from smplicit.core.cut_encoder import OcclusionImager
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
    shape = body.default_shape(1)
    key = _direction_key(weights.cut_encoder, body, shape, code.cluster, repr(params), param)
    cached = _read_direction(key, len(code.z_cut))
    if cached is not None:
        return cached
    imager = OcclusionImager(body, model.spec(code.cluster))
    occlusion = [imager(make_garment(body, shape, code.cluster,
                                     replace(params, **{param: x})).covered_body_vertices)
                 for x in (lo, hi)]
    with torch.no_grad():
        z = weights.cut_encoder(torch.from_numpy(np.stack(occlusion)))
    step = (z[1] - z[0]).float()
    _write_direction(key, step)
    return step


# A direction costs two procedural garments (about 1 s, open3d's import included) and depends
# only on the encoder, the body and the prototype: it is kept on disk, keyed by all three.
_DIRECTIONS_FILE = "latent_directions.json"


def _direction_key(encoder: torch.nn.Module, body, shape: torch.Tensor, cluster: str,
                   params: str, param: str) -> str:
    digest = hashlib.sha256(f"1|{type(body).__name__}|{cluster}|{params}|{param}".encode())
    for name, tensor in sorted(encoder.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().float().contiguous().numpy().tobytes())
    with torch.no_grad():
        digest.update(body.rest(shape).vertices.float().contiguous().numpy().tobytes())
    return digest.hexdigest()[:32]


def _directions_path():
    from smplicit.core.precision import cache_dir

    return cache_dir() / _DIRECTIONS_FILE


def _read_direction(key: str, size: int) -> torch.Tensor | None:
    try:
        value = json.loads(_directions_path().read_text(encoding="utf-8")).get(key)
    except (OSError, ValueError, AttributeError):
        return None
    if not isinstance(value, list) or len(value) != size:
        return None
    return torch.tensor(value, dtype=torch.float32)


def _write_direction(key: str, step: torch.Tensor) -> None:
    """Best effort: a cache that cannot be written costs the next edit a second."""
    path = _directions_path()
    try:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            data = data if isinstance(data, dict) else {}
        except (OSError, ValueError):
            data = {}
        data[key] = [float(x) for x in step]
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, json.dumps(data).encode("utf-8"))
    except OSError:
        pass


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

