"""``glb_bytes``: one node, mesh and material per layer, and with a skin the 24 joint nodes
and one glTF skin per canonical pose."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from smplicit.body.joints import NUM_JOINTS, SMPL_JOINT_NAMES, SMPL_PARENTS
from smplicit.formats.layered import LAYER_COLORS
from smplicit.gltf.buffers import (
    ARRAY_BUFFER,
    ELEMENT_ARRAY_BUFFER,
    FLOAT,
    UINT8,
    UINT32,
    GlbBuffer,
    glb_container,
)
from smplicit.gltf.materials import DEFAULT_COLOR, rgba, vertex_color_data
from smplicit.gltf.skin import SkinData, SkinnedLayer

GENERATOR = "smplicit-pipeline"
_RIGID_TOL = 1e-4  # |R^T R - I| of a joint's local rotation: float32 transforms reach 1e-6


def glb_bytes(layers: Mapping[str, tuple[np.ndarray, np.ndarray]],
              colors: Mapping[str, Any] | None = None,
              vertex_colors: Mapping[str, np.ndarray] | None = None,
              skin: SkinData | None = None) -> bytes:
    """Binary glTF of one person: one node, mesh and material per layer, each named after the
    layer, in the order of ``layers``; layers with no face are left out.

    layers: layer -> (vertices (V, 3) float world metres, faces (F, 3) int).
    colors: layer -> the material's base colour (``rgba``); default ``LAYER_COLORS``, or
        white for a layer with vertex colours (glTF multiplies the two). Written as
        value / 255, as the project's GLBs always were (glTF reads it as linear).
    vertex_colors: layer -> (V, 3|4) uint8 or float in [0, 1]: COLOR_0, stored as given
        (glTF reads it as linear: convert sRGB colours with ``srgb_to_linear``).
    skin: every written layer skinned (module doc): POSITION is then its
        ``SkinnedLayer.vertices`` (the bind pose; same count as ``layers``' vertices).
    """
    colors, vertex_colors = colors or {}, vertex_colors or {}
    written = _check_layers(layers, vertex_colors, skin)
    buf = GlbBuffer()
    nodes: list[dict[str, Any]] = []
    meshes: list[dict[str, Any]] = []
    materials: list[dict[str, Any]] = []
    # One skin per canonical pose used, in the order the layers first use it.
    skin_of: dict[str, int] = {}
    for name in written:
        bound = skin.layers[name] if skin is not None else None
        attributes, indices = _layer_primitive(buf, name, layers[name], vertex_colors.get(name),
                                               bound)
        default = (255, 255, 255) if name in vertex_colors else LAYER_COLORS.get(name,
                                                                                 DEFAULT_COLOR)
        base = rgba(colors.get(name, default), f"glb_bytes colour of {name!r}")
        materials.append({
            "name": name, "doubleSided": True,
            "pbrMetallicRoughness": {"baseColorFactor": [c / 255.0 for c in base],
                                     "metallicFactor": 0.0, "roughnessFactor": 0.9}})
        meshes.append({"name": name, "primitives": [
            {"attributes": attributes, "indices": indices, "material": len(materials) - 1,
             "mode": 4}]})
        node: dict[str, Any] = {"name": name, "mesh": len(meshes) - 1}
        if bound is not None:
            node["skin"] = skin_of.setdefault(bound.canonical_pose, len(skin_of))
        nodes.append(node)
    gltf: dict[str, Any] = {"asset": {"version": "2.0", "generator": GENERATOR}, "scene": 0}
    scene_nodes = list(range(len(nodes)))
    if skin is not None:
        first = len(nodes)
        nodes += _joint_nodes(skin.joint_globals, first)
        scene_nodes.append(first + SMPL_PARENTS.index(-1))
        gltf["skins"] = _skins(buf, skin, list(skin_of), first)
    gltf.update(scenes=[{"nodes": scene_nodes}], nodes=nodes, meshes=meshes,
                materials=materials, accessors=buf.accessors, bufferViews=buf.views,
                buffers=[{"byteLength": buf.size}])
    return glb_container(gltf, b"".join(buf.chunks))


def _check_layers(layers: Mapping[str, tuple[np.ndarray, np.ndarray]],
                  vertex_colors: Mapping[str, np.ndarray], skin: SkinData | None) -> list[str]:
    """The layers ``glb_bytes`` writes (those with a face); raises on colours for an unknown
    layer or a skin that misses a written one."""
    written = [name for name, (_, f) in layers.items() if len(f)]
    if not written:
        raise ValueError(f"glb_bytes: no layer has a face (layers: {list(layers)}); a glTF "
                         "scene needs a mesh")
    for name in vertex_colors:
        if name not in layers:
            raise ValueError(f"glb_bytes: vertex colours for {name!r}, which is not a layer "
                             f"(layers: {list(layers)})")
    if skin is not None:
        missing = [name for name in written if name not in skin.layers]
        if missing:
            raise ValueError(f"glb_bytes: the skin has no data for layers {missing} (it has "
                             f"{list(skin.layers)}); a partly skinned person would show two poses")
    return written


def _layer_primitive(buf: GlbBuffer, name: str, mesh: tuple[np.ndarray, np.ndarray],
                     vertex_colors: np.ndarray | None, bound: SkinnedLayer | None,
                     ) -> tuple[dict[str, int], int]:
    """One layer's accessors in ``buf``: (attributes, index accessor). ``mesh``: vertices
    (V, 3), faces (F, 3); with ``bound``, POSITION is its bind pose and JOINTS_n / WEIGHTS_n
    are written, 4 joints each."""
    v = np.asarray(mesh[0], np.float32)
    f = np.asarray(mesh[1])
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"glb_bytes layer {name!r}: expected vertices (V, 3) and faces "
                         f"(F, 3), got {v.shape} and {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"glb_bytes layer {name!r}: face indices must lie in [0, {len(v)})"
                         f", got [{f.min()}, {f.max()}]")
    if bound is not None:
        if len(bound.vertices) != len(v):
            raise ValueError(f"glb_bytes layer {name!r}: the skin has {len(bound.vertices)}"
                             f" bind-pose vertices, the mesh {len(v)}")
        v = bound.vertices
    indices = buf.add(f.astype(np.uint32).reshape(-1), UINT32, "SCALAR",
                      ELEMENT_ARRAY_BUFFER, bounds=True)
    attributes = {"POSITION": buf.add(v, FLOAT, "VEC3", ARRAY_BUFFER, bounds=True)}
    if vertex_colors is not None:
        data, component, normalized = vertex_color_data(vertex_colors, len(v),
                                                     f"glb_bytes layer {name!r}")
        kind = "VEC4" if data.shape[1] == 4 else "VEC3"
        attributes["COLOR_0"] = buf.add(data, component, kind, ARRAY_BUFFER, normalized)
    if bound is not None:
        for s in range(bound.joints.shape[1] // 4):
            cols = slice(4 * s, 4 * s + 4)
            attributes[f"JOINTS_{s}"] = buf.add(bound.joints[:, cols], UINT8, "VEC4",
                                                ARRAY_BUFFER)
            attributes[f"WEIGHTS_{s}"] = buf.add(bound.weights[:, cols], FLOAT, "VEC4",
                                                 ARRAY_BUFFER)
    return attributes, indices


def _skins(buf: GlbBuffer, skin: SkinData, poses: list[str], first: int) -> list[dict[str, Any]]:
    """One glTF skin per canonical pose in ``poses``, over the joint nodes from ``first``."""
    joints = list(range(first, first + NUM_JOINTS))
    root = first + SMPL_PARENTS.index(-1)
    skins = []
    for pose in poses:
        ibm = skin.inverse_bind[pose].copy()
        ibm[:, 3] = (0.0, 0.0, 0.0, 1.0)  # glTF: the last row must be exactly this
        # glTF matrices are column-major: store each transposed.
        acc = buf.add(ibm.transpose(0, 2, 1).astype(np.float32).reshape(NUM_JOINTS, 16),
                      FLOAT, "MAT4")
        skins.append({"name": f"bind_{pose}", "inverseBindMatrices": acc,
                      "joints": joints, "skeleton": root,
                      "extras": {"canonical_pose": pose}})
    return skins


def _quaternion(r: np.ndarray) -> list[float]:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (3, 3) (Shepperd's method)."""
    m = r
    trace = np.trace(m)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q) / np.linalg.norm(q)
    return [float(x) for x in (q if q[3] >= 0 else -q)]


def _joint_nodes(globals_: np.ndarray, first: int) -> list[dict[str, Any]]:
    """The 24 joint nodes (indices ``first`` ...): local TRS = inv(G_parent) G_j."""
    nodes = []
    for j, name in enumerate(SMPL_JOINT_NAMES):
        parent = SMPL_PARENTS[j]
        local = globals_[j] if parent < 0 else np.linalg.inv(globals_[parent]) @ globals_[j]
        r = local[:3, :3]
        err = float(np.abs(r.T @ r - np.eye(3)).max())
        affine = np.abs(local[3] - [0, 0, 0, 1]).max() <= 1e-9
        if err > _RIGID_TOL or np.linalg.det(r) <= 0 or not affine:
            raise ValueError(f"SkinData: joint {name!r}'s local transform is not a rotation + "
                             f"translation (|R^T R - I| = {err:.2g}, det {np.linalg.det(r):.4f})")
        node: dict[str, Any] = {"name": name, "rotation": _quaternion(r),
                                "translation": [float(x) for x in local[:3, 3]]}
        children = [first + c for c, p in enumerate(SMPL_PARENTS) if p == j]
        if children:
            node["children"] = children
        nodes.append(node)
    return nodes

