"""Layered meshes of the fitted people: GLB/OBJ export.

The ``layered_meshes`` format (npz, written by the meshing stage, read by ``render_check``)
is ``smplicit.formats.layered``'s, re-exported here with ``LAYERS`` and ``LAYER_COLORS``: for every
person id P and layer L, ``p{P}__{L}__v`` float32 (V, 3) world-frame vertices, metres, and
``p{P}__{L}__f`` int32 (F, 3) faces; in memory a ``Layered`` dict.

``export_bundle`` turns it into the files of a ``bundle`` artifact: ``person{P}.glb`` (one
scene per person, one named node per layer) and ``person{P}_{L}.obj`` per layer. Everything
here is a pure function of its arguments; the bytes are deterministic. The GLB writer is
``smplicit.gltf``; given a person's
``SkinData`` the GLB is animation-ready (skinned to the body's joints).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from smplicit.core.clusters import GARMENT_CLASSES
from smplicit.formats.layered import (
    LAYER_COLORS,
    LAYERS,
    Layered,
    layered_from_npz,
    layered_to_npz,
    normalise_layered,
)
from smplicit.formats.layered import check_layer as _check_layer
from smplicit.formats.layered import check_mesh as _check_mesh
from smplicit.gltf import SkinData, glb_bytes

__all__ = [
    "LAYERS",
    "LAYER_CLASS",
    "LAYER_COLORS",
    "Layered",
    "export_bundle",
    "layered_from_npz",
    "layered_to_npz",
    "obj_bytes",
    "person_glb",
]

LAYER_CLASS: dict[str, str | None] = {"body": None, **{c: c for c in GARMENT_CLASSES}}
"""Layer -> garment class of ``GARMENT_CLASSES``; the body layer is skin (None)."""


def obj_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """Wavefront OBJ of one mesh: ``v`` lines (9 significant digits: float32 round-trips
    exactly), then 1-based ``f`` lines. vertices (V, 3) float, faces (F, 3) int."""
    v, f = _check_mesh(vertices, faces, "obj_bytes")
    # One %-format over the whole array: the same text as np.savetxt, 4x faster.
    text = (f"# {len(v)} vertices, {len(f)} faces\n"
            + ("v %.9g %.9g %.9g\n" * len(v)) % tuple(v.ravel().tolist())
            + ("f %d %d %d\n" * len(f)) % tuple((f.astype(np.int64) + 1).ravel().tolist()))
    return text.encode("ascii")


def person_glb(layers: Mapping[str, tuple[np.ndarray, np.ndarray]],
               colors: Mapping[str, Any] | None = None,
               vertex_colors: Mapping[str, np.ndarray] | None = None,
               skin: SkinData | None = None) -> bytes:
    """Binary glTF of one person (``smplicit.gltf.glb_bytes``): one node (and one mesh, and
    one material) per layer, named after the layer (``body``, ``upper``, ``coat``, ``pants``,
    ``skirt``, ``hair``, ``shoes``), in ``LAYERS`` order.

    layers: layer -> (vertices (V, 3) float world metres, faces (F, 3) int); layers with no
    face are left out. colors: layer -> sRGB, 3 or 4 ints 0..255 or floats in [0, 1];
    layers not given use ``LAYER_COLORS``. vertex_colors: layer -> (V, 3|4) uint8 or float
    in [0, 1] (COLOR_0, linear: ``smplicit.gltf.srgb_to_linear``). skin:
    ``smplicit.gltf.SkinData`` covering every layer with faces (``skin_for_layers``): the
    layers are then stored in their bind pose and skinned to the body's joints, posed in the
    fitted pose (the ``smplicit.gltf`` module doc).
    """
    checked = {}
    for layer in sorted(layers, key=lambda name: (LAYERS.index(name) if name in LAYERS
                                                  else len(LAYERS), name)):
        _check_layer(layer, "person_glb")
        checked[layer] = _check_mesh(*layers[layer], where=f"person_glb layer {layer!r}")
    return glb_bytes(checked, colors, vertex_colors, skin)


def export_bundle(layered: Mapping[Any, Any],
                  colors: Mapping[str, Any] | None = None,
                  skins: Mapping[int, SkinData] | None = None,
                  vertex_colors: Mapping[int, Mapping[str, np.ndarray]] | None = None
                  ) -> dict[str, bytes]:
    """Files of a ``bundle`` artifact: ``person{P}.glb`` (``person_glb``) and
    ``person{P}_{L}.obj`` (``obj_bytes``) for every person P and layer L.

    layered: ``{person id: {layer: (vertices, faces)}}`` or the flat ``layered_meshes`` npz
    dict. A person whose layers all lack faces gets OBJ files but no GLB (glTF needs a mesh).
    skins: person id -> ``SkinData`` for an animation-ready GLB of that person (the OBJ
    files stay posed); people not in it get a static GLB. vertex_colors: person id ->
    layer -> (V, 3|4) COLOR_0 (``person_glb``).
    """
    files: dict[str, bytes] = {}
    skins, vertex_colors = skins or {}, vertex_colors or {}
    for person, layers in normalise_layered(layered).items():
        if any(len(f) for _, f in layers.values()):
            files[f"person{person}.glb"] = person_glb(
                layers, colors, vertex_colors.get(person), skins.get(person))
        for layer, (v, f) in layers.items():
            files[f"person{person}_{layer}.obj"] = obj_bytes(v, f)
    return files
