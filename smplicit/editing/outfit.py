"""Dress a body in named prototype garments and write a layered GLB.

The command is ``smplicit.cli.generate``.

The GLB (``smplicit.gltf``) has one named node per layer: ``body`` and one
per garment, named after its layer (``upper``, ``pants``, ``skirt``, ``hair``, ``shoes``;
a second upper-body garment, e.g. an open jacket over a T-shirt, is the ``coat`` layer).
Garments are listed inner to outer. Both shoes are one ``shoes`` node. Vertices are in the
world frame of the conventions (Y up, the body faces +Z), metres; no translation, so the
pelvis is at (0, -0.22, 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from smplicit.body import BodyModel, canonical_pose
from smplicit.core.dressing import DressConfig, PersonBody, code_record, mesh_person
from smplicit.core.model import GarmentCode, Reconstruction, SMPLicit
from smplicit.formats.fileio import atomic_write_bytes
from smplicit.gltf import SkinData, glb_bytes, skin_for_layers

POSES = ("t", "a", "walk")
SECOND_LAYER = {"upper": "coat"}
"""Layer of a second garment of the same cluster (the one listed later, i.e. outer)."""


@dataclass(frozen=True)
class Outfit:
    """A dressed body: layer -> (vertices (V, 3) float32 world metres, faces (F, 3) int32),
    which prototype went into which layer, and optionally the skin that makes its GLB
    animation-ready (``smplicit.gltf``)."""

    layers: dict[str, tuple[np.ndarray, np.ndarray]]
    garment_layer: dict[str, str]
    skin: SkinData | None = None


def parse_shape(text: str | None, body: BodyModel) -> torch.Tensor:
    """``"gender=0.2,height=0.7"`` -> (1, S) shape: the average shape with those entries set.

    Names are the body model's shape parameters (Anny: gender, age, muscle, weight, height,
    proportions, each in [0, 1])."""
    shape = body.default_shape(1).clone()
    if not text:
        return shape
    names = list(getattr(body, "phenotype_names", ()))
    for item in text.split(","):
        if not item.strip():
            continue
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"--shape: expected name=value, got {item!r}")
        if key not in names:
            raise ValueError(f"--shape: unknown parameter {key!r}; the {body.name} body has "
                             f"{', '.join(names) or 'no named shape parameters'}")
        try:
            x = float(value)
        except ValueError:
            raise ValueError(f"--shape: {key} needs a number, got {value!r}") from None
        if not 0.0 <= x <= 1.0:
            raise ValueError(f"--shape: {key} must be in [0, 1], got {x}")
        shape[0, names.index(key)] = x
    return shape


def make_pose(kind: str, seed: int = 0) -> torch.Tensor:
    """(1, 24, 3) pose: ``t`` (zero), ``a`` (the canonical A-pose: hips opened) or ``walk``
    (arms down, a walking stance, facing the camera; ``seed`` draws its details)."""
    if kind in ("t", "a"):
        return canonical_pose(kind, 1)
    if kind == "walk":
        from smplicit.synth.poses import sample_pose

        return sample_pose(np.random.default_rng(seed), arm_style="down", leg_style="walk",
                           turn=0.0)
    raise ValueError(f"--pose must be one of {', '.join(POSES)}, got {kind!r}")


def resolve_garments(model: SMPLicit, names: list[str]) -> list[GarmentCode]:
    """Prototype codes by name, with errors that say what is known and what is missing."""
    from smplicit.core.clusters import get_spec
    from smplicit.synth.garment_params import PROTOTYPES

    if not names:
        raise ValueError("--garments: give at least one prototype name")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"--garments: each prototype once, got {', '.join(repeated)} twice")
    known = model.prototype_names()
    codes = []
    for name in names:
        if name in known:
            codes.append(model.prototype(name))
        elif name in PROTOTYPES:
            cluster = PROTOTYPES[name].cluster
            path = model.weights_dir / f"{get_spec(cluster).name}.pt"
            raise ValueError(f"prototype {name!r} is a {cluster} garment, but {path} does not "
                             f"exist yet (train it: python -m smplicit.cli.train --cluster "
                             f"{cluster} --out runs/{cluster} --export {path}); known now: "
                             f"{', '.join(known) or 'none'}")
        else:
            raise ValueError(f"unknown prototype {name!r}; known: {', '.join(known) or 'none'}"
                             f" (weights in {model.weights_dir})")
    return codes


def assign_layers(codes: list[GarmentCode]) -> list[str]:
    """Layer of each garment: its cluster, or ``SECOND_LAYER`` for a second one of it."""
    layers = []
    for code in codes:
        layer = code.cluster
        if layer in layers:
            layer = SECOND_LAYER.get(code.cluster)
            if layer is None or layer in layers:
                taken = [c.name for c in codes if c.cluster == code.cluster]
                raise ValueError(f"too many {code.cluster} garments ({', '.join(taken)}): "
                                 f"one per layer")
        layers.append(layer)
    return layers


def outfit_from(rec: Reconstruction, codes: list[GarmentCode], layers: list[str]) -> Outfit:
    """Layered meshes of a reconstruction (the right shoe joins the left one's layer)."""
    out = {"body": (rec.body.vertices[0].numpy().astype(np.float32),
                    rec.body.faces.numpy().astype(np.int32))}
    by_name = {}
    for g in rec.garments:
        by_name.setdefault(g.name.removesuffix("-right") if g.cluster == "shoes" else g.name,
                           []).append(g)
    for code, layer in zip(codes, layers):
        parts = [g for g in by_name.get(code.name, []) if len(g.faces)]
        if not parts:
            continue
        verts, faces, offset = [], [], 0
        for g in parts:
            verts.append(g.vertices)
            faces.append(g.faces + offset)
            offset += len(g.vertices)
        out[layer] = (np.concatenate(verts).astype(np.float32),
                      np.concatenate(faces).astype(np.int32))
    return Outfit(out, {c.name: layer for c, layer in zip(codes, layers)})


def generate(model: SMPLicit, names: list[str], shape: torch.Tensor, pose: torch.Tensor,
             resolution: int = 128) -> Outfit:
    """Dress the body of ``shape`` (1, S) in ``pose`` (1, 24, 3) with prototypes ``names``:
    meshed, layered and posed as the pipeline does (``smplicit.core.dressing``), and skinned."""
    codes = resolve_garments(model, names)
    layers = assign_layers(codes)
    transl = torch.zeros(1, 3)
    with torch.no_grad():
        posed = model.body(shape, pose, transl)
    dressed = mesh_person(model, PersonBody(1, shape, pose, transl, posed),
                          [code_record(c, la) for c, la in zip(codes, layers)],
                          DressConfig(resolution=resolution))
    skin = skin_for_layers(model.body, shape, pose, transl, dressed.canonical, influences=8,
                           posed={la: v for la, (v, _) in dressed.layers.items()})
    return Outfit(dressed.layers, {c.name: la for c, la in zip(codes, layers)}, skin)


def write_glb(outfit: Outfit, path: Path) -> None:
    """The outfit as a GLB (``smplicit.gltf``; skinned when it has a skin), atomically."""
    atomic_write_bytes(Path(path), glb_bytes(outfit.layers, skin=outfit.skin))
