"""One image's people as layered meshes, and their ``layered_meshes`` npz form.

In memory a ``Layered`` dict ``{person id: {layer: (vertices, faces)}}``: vertices (V, 3)
float32 world frame (posed; the frame of the image's camera), metres, faces (F, 3) int32.
On disk (npz, written by the meshing stage and by ``smplicit.cli.edit``): ``p{P}__{L}__v`` and
``p{P}__{L}__f`` for every person P and layer L of ``LAYERS`` that exists, and optionally
``p{P}__{L}__c``: (V, 3) uint8 sRGB vertex colours (``smplicit.render.vertex_colors``).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from smplicit.geometry.layers import LAYERS

__all__ = ["LAYER_COLORS", "LayerColors", "Layered", "check_layer", "check_mesh",
           "colors_from_npz", "layered_from_npz", "layered_to_npz", "normalise_layered"]

LAYER_COLORS: dict[str, tuple[int, int, int]] = {
    "body": (224, 172, 140), "upper": (40, 90, 220), "coat": (150, 60, 200),
    "pants": (40, 160, 70), "skirt": (230, 60, 60), "hair": (120, 70, 30),
    "shoes": (245, 200, 30)}
"""Layer -> sRGB colour (one per garment class), shared by the exports and the check images."""

Layered = dict[int, dict[str, tuple[np.ndarray, np.ndarray]]]
"""person id -> layer -> (vertices (V, 3) float32 world, faces (F, 3) int32)."""

LayerColors = dict[int, dict[str, np.ndarray]]
"""person id -> layer -> (V, 3) uint8 sRGB vertex colours."""

_KEY_RE = re.compile(r"^p(\d+)__([A-Za-z0-9_]+?)__([vf])$")
_COLOR_RE = re.compile(r"^p(\d+)__([A-Za-z0-9_]+?)__c$")


def check_mesh(vertices: Any, faces: Any, where: str) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float32, faces (F, 3) int32), checked; errors name ``where``."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or not np.issubdtype(v.dtype, np.floating):
        raise ValueError(f"{where}: vertices must be float (V, 3), got {v.dtype} {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not (np.issubdtype(f.dtype, np.integer) or f.size == 0):
        raise ValueError(f"{where}: faces must be integer (F, 3), got {f.dtype} {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"{where}: face indices must lie in [0, {len(v)}), got "
                         f"[{f.min()}, {f.max()}]")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{where}: vertices contain non-finite values")
    return v.astype(np.float32), f.astype(np.int32)


def check_layer(layer: str, where: str) -> None:
    if layer not in LAYERS:
        raise ValueError(f"{where}: unknown layer {layer!r}; layers: {list(LAYERS)}")


def layered_from_npz(data: Mapping[str, np.ndarray]) -> Layered:
    """Parse a ``layered_meshes`` npz dict. Keys not of the form ``p{P}__{L}__{v|f}`` are
    ignored (room for metadata); a known key with an unknown layer, a ``v`` without its ``f``
    (or the reverse) or a malformed array is a ValueError naming the key."""
    parts: dict[tuple[int, str], dict[str, np.ndarray]] = {}
    for key, array in data.items():
        match = _KEY_RE.match(key)
        if match is None:
            continue
        person, layer, what = int(match.group(1)), match.group(2), match.group(3)
        check_layer(layer, f"layered_meshes key {key!r}")
        parts.setdefault((person, layer), {})[what] = array
    out: Layered = {}
    for (person, layer), arrays in sorted(parts.items()):
        where = f"layered_meshes p{person}__{layer}"
        if set(arrays) != {"v", "f"}:
            lacking = "f" if "v" in arrays else "v"
            raise ValueError(f"{where}: has no array 'p{person}__{layer}__{lacking}'")
        out.setdefault(person, {})[layer] = check_mesh(arrays["v"], arrays["f"], where)
    return out


def normalise_layered(layered: Mapping[Any, Any]) -> Layered:
    """A ``Layered`` dict, or the flat npz form (str keys), checked and normalised."""
    if any(isinstance(k, str) for k in layered):
        return layered_from_npz(layered)
    out: Layered = {}
    for person in sorted(layered):
        if isinstance(person, bool) or not isinstance(person, int | np.integer) or person < 0:
            raise ValueError(f"layered meshes: person ids must be ints >= 0, got {person!r}")
        for layer, mesh in layered[person].items():
            where = f"layered meshes person {person} layer {layer!r}"
            check_layer(layer, where)
            if not isinstance(mesh, tuple | list) or len(mesh) != 2:
                raise ValueError(f"{where}: expected (vertices, faces), got {type(mesh).__name__}")
            out.setdefault(int(person), {})[layer] = check_mesh(mesh[0], mesh[1], where)
    return out


def layered_to_npz(layered: Mapping[int, Mapping[str, tuple[np.ndarray, np.ndarray]]],
                   colors: Mapping[int, Mapping[str, np.ndarray]] | None = None
                   ) -> dict[str, np.ndarray]:
    """The ``layered_meshes`` npz dict of ``{person id: {layer: (vertices, faces)}}`` and,
    optionally, their vertex colours (``LayerColors``; each (V, 3) uint8 of its layer)."""
    out = {}
    checked = normalise_layered(layered)
    for person, layers in checked.items():
        for layer, (v, f) in layers.items():
            out[f"p{person}__{layer}__v"] = v
            out[f"p{person}__{layer}__f"] = f
    for person, layers in (colors or {}).items():
        for layer, c in layers.items():
            where = f"layered colours of person {person} layer {layer!r}"
            if layer not in checked.get(person, {}):
                raise ValueError(f"{where}: no such mesh")
            c = np.asarray(c)
            if c.dtype != np.uint8 or c.shape != checked[person][layer][0].shape:
                raise ValueError(f"{where}: expected uint8 {checked[person][layer][0].shape}, "
                                 f"got {c.dtype} {c.shape}")
            out[f"p{person}__{layer}__c"] = c
    return out


def colors_from_npz(data: Mapping[str, np.ndarray]) -> LayerColors:
    """The vertex colours of a ``layered_meshes`` npz dict (``{}`` when it has none); one
    whose shape is not its mesh's (V, 3) uint8 is a ValueError naming the key."""
    out: LayerColors = {}
    for key, array in data.items():
        match = _COLOR_RE.match(key)
        if match is None:
            continue
        person, layer = int(match.group(1)), match.group(2)
        check_layer(layer, f"layered_meshes key {key!r}")
        verts = data.get(f"p{person}__{layer}__v")
        c = np.asarray(array)
        if verts is None or c.dtype != np.uint8 or c.shape != np.shape(verts):
            raise ValueError(f"layered_meshes key {key!r}: expected uint8 colours shaped like "
                             f"its vertices {None if verts is None else np.shape(verts)}, got "
                             f"{c.dtype} {c.shape}")
        out.setdefault(person, {})[layer] = c
    return out
