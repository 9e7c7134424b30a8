"""Layered meshes of the fitted people: the ``layered_meshes`` format, GLB/OBJ export.

``layered_meshes`` (npz, written by the meshing stage, read by ``render_check``): for every
person id P and layer L of ``LAYERS`` that exists, ``p{P}__{L}__v`` float32 (V, 3) vertices in
the world frame (posed; the frame of the ``bodies`` camera), metres, and ``p{P}__{L}__f``
int32 (F, 3) vertex indices. In memory the same data is a ``Layered`` dict
``{person id: {layer: (vertices, faces)}}`` (``layered_from_npz`` / ``layered_to_npz``).

``export_bundle`` turns it into the files of a ``bundle`` artifact: ``person{P}.glb`` (one
scene per person, one named node per layer) and ``person{P}_{L}.obj`` per layer. Everything
here is a pure function of its arguments; the bytes are deterministic.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from smplicit.formats.label_maps import GARMENT_CLASSES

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

LAYERS: tuple[str, ...] = ("body", "upper", "coat", "pants", "skirt", "hair", "shoes")
"""Mesh layers of one person, inner to outer where they overlap: the body, then garments."""
LAYER_CLASS: dict[str, str | None] = {"body": None, **{c: c for c in GARMENT_CLASSES}}
"""Layer -> garment class of ``GARMENT_CLASSES``; the body layer is skin (None)."""
LAYER_COLORS: dict[str, tuple[int, int, int]] = {
    "body": (224, 172, 140), "upper": (40, 90, 220), "coat": (150, 60, 200),
    "pants": (40, 160, 70), "skirt": (230, 60, 60), "hair": (120, 70, 30),
    "shoes": (245, 200, 30)}
"""Layer -> sRGB colour (one per garment class), shared by the exports and the check images."""

Layered = dict[int, dict[str, tuple[np.ndarray, np.ndarray]]]
"""person id -> layer -> (vertices (V, 3) float32 world, faces (F, 3) int32)."""

_KEY_RE = re.compile(r"^p(\d+)__([A-Za-z0-9_]+?)__([vf])$")


def _check_mesh(vertices: Any, faces: Any, where: str) -> tuple[np.ndarray, np.ndarray]:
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


def _check_layer(layer: str, where: str) -> None:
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
        _check_layer(layer, f"layered_meshes key {key!r}")
        parts.setdefault((person, layer), {})[what] = array
    out: Layered = {}
    for (person, layer), arrays in sorted(parts.items()):
        where = f"layered_meshes p{person}__{layer}"
        if set(arrays) != {"v", "f"}:
            lacking = "f" if "v" in arrays else "v"
            raise ValueError(f"{where}: has no array 'p{person}__{layer}__{lacking}'")
        out.setdefault(person, {})[layer] = _check_mesh(arrays["v"], arrays["f"], where)
    return out


def _as_layered(layered: Mapping[Any, Any]) -> Layered:
    """A ``Layered`` dict, or the flat npz form (str keys), checked and normalised."""
    if any(isinstance(k, str) for k in layered):
        return layered_from_npz(layered)
    out: Layered = {}
    for person in sorted(layered):
        if isinstance(person, bool) or not isinstance(person, int | np.integer) or person < 0:
            raise ValueError(f"layered meshes: person ids must be ints >= 0, got {person!r}")
        for layer, mesh in layered[person].items():
            where = f"layered meshes person {person} layer {layer!r}"
            _check_layer(layer, where)
            if not isinstance(mesh, tuple | list) or len(mesh) != 2:
                raise ValueError(f"{where}: expected (vertices, faces), got {type(mesh).__name__}")
            out.setdefault(int(person), {})[layer] = _check_mesh(mesh[0], mesh[1], where)
    return out


def layered_to_npz(layered: Mapping[int, Mapping[str, tuple[np.ndarray, np.ndarray]]]
                   ) -> dict[str, np.ndarray]:
    """The ``layered_meshes`` npz dict of ``{person id: {layer: (vertices, faces)}}``."""
    out = {}
    for person, layers in _as_layered(layered).items():
        for layer, (v, f) in layers.items():
            out[f"p{person}__{layer}__v"] = v
            out[f"p{person}__{layer}__f"] = f
    return out


def obj_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """Wavefront OBJ of one mesh: ``v`` lines (9 significant digits: float32 round-trips
    exactly), then 1-based ``f`` lines. vertices (V, 3) float, faces (F, 3) int."""
    v, f = _check_mesh(vertices, faces, "obj_bytes")
    # One %-format over the whole array: the same text as np.savetxt, 4x faster.
    text = (f"# {len(v)} vertices, {len(f)} faces\n"
            + ("v %.9g %.9g %.9g\n" * len(v)) % tuple(v.ravel().tolist())
            + ("f %d %d %d\n" * len(f)) % tuple((f.astype(np.int64) + 1).ravel().tolist()))
    return text.encode("ascii")


def _rgba(color: Any, where: str) -> list[int]:
    c = np.asarray(color, np.float64)
    if c.shape not in ((3,), (4,)) or not np.all(np.isfinite(c)) or c.min() < 0:
        raise ValueError(f"{where}: expected 3 or 4 numbers (0..255, or floats in [0, 1]), "
                         f"got {color!r}")
    if np.issubdtype(np.asarray(color).dtype, np.floating) and c.max() <= 1.0:
        c = c * 255.0
    if c.max() > 255:
        raise ValueError(f"{where}: colour components above 255: {color!r}")
    rgba = [round(float(x)) for x in c]
    return rgba + [255] * (4 - len(rgba))


def person_glb(layers: Mapping[str, tuple[np.ndarray, np.ndarray]],
               colors: Mapping[str, Any] | None = None) -> bytes:
    """Binary glTF of one person: one node (and one mesh, and one material) per layer, named
    after the layer (``body``, ``upper``, ``coat``, ``pants``, ``skirt``, ``hair``, ``shoes``),
    in ``LAYERS`` order.

    layers: layer -> (vertices (V, 3) float world metres, faces (F, 3) int); layers with no
    face are left out. colors: layer -> sRGB, 3 or 4 ints 0..255 or floats in [0, 1];
    layers not given use ``LAYER_COLORS``.
    """
    import trimesh

    scene = trimesh.Scene()
    for layer in sorted(layers, key=lambda name: (LAYERS.index(name) if name in LAYERS
                                                  else len(LAYERS), name)):
        _check_layer(layer, "person_glb")
        v, f = _check_mesh(*layers[layer], where=f"person_glb layer {layer!r}")
        if len(f) == 0:
            continue
        color = (colors or {}).get(layer, LAYER_COLORS[layer])
        material = trimesh.visual.material.PBRMaterial(
            name=layer, baseColorFactor=_rgba(color, f"person_glb colour of {layer!r}"),
            metallicFactor=0.0, roughnessFactor=0.9, doubleSided=True)
        mesh = trimesh.Trimesh(v, f, process=False,
                               visual=trimesh.visual.TextureVisuals(material=material))
        scene.add_geometry(mesh, node_name=layer, geom_name=layer)
    return scene.export(file_type="glb")


def export_bundle(layered: Mapping[Any, Any],
                  colors: Mapping[str, Any] | None = None) -> dict[str, bytes]:
    """Files of a ``bundle`` artifact: ``person{P}.glb`` (``person_glb``) and
    ``person{P}_{L}.obj`` (``obj_bytes``) for every person P and layer L.

    layered: ``{person id: {layer: (vertices, faces)}}`` or the flat ``layered_meshes`` npz
    dict. A person whose layers all lack faces gets OBJ files but no GLB (glTF needs a mesh).
    """
    files: dict[str, bytes] = {}
    for person, layers in _as_layered(layered).items():
        if any(len(f) for _, f in layers.values()):
            files[f"person{person}.glb"] = person_glb(layers, colors)
        for layer, (v, f) in layers.items():
            files[f"person{person}_{layer}.obj"] = obj_bytes(v, f)
    return files
