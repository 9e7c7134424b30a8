"""Binary glTF (GLB) of a layered person: one mesh per layer, optionally skinned and coloured.

The one GLB writer of the project (``stages.mesh_export.person_glb``, ``smplicit.generate``
and the editors call it). ``glb_bytes`` is a pure function: the same arguments give the same
bytes.

Without a skin a layer's node holds its posed (world-frame) vertices, as the pipeline always
wrote them. With a ``SkinData`` every layer is skinned to the body's 24 joints so that the
outfit poses in Blender or three.js, with the project's own skinning rule carried exactly:

* the joint nodes (``SMPL_JOINT_NAMES``, parented by ``SMPL_PARENTS``) carry the global
  transforms G_j of the fitted (target) pose, as translation + rotation per node;
* a layer's POSITION is its canonical-pose (bind) vertices: a garment's in its cluster's
  canonical pose (``"t"`` upper, coat, hair, shoes; ``"a"`` pants, skirt), the body's in the
  zero pose ``"t"``;
* there is one glTF skin per canonical pose c, its inverse bind matrices inv(G_j^c), so a
  viewer's joint matrix G_j inv(G_j^c) is exactly the project's dst_j inv(src_j)
  (``smplicit.body.skinning.relative_transforms``): joint global = T-pose-to-pose transform
  ``BodyOutput.transforms`` times the rest joint's translation, which cancels;
* JOINTS_0 / WEIGHTS_0 hold each vertex's top 4 weights, renormalised (a garment vertex takes
  its closest canonical-body vertex's weights, ``point_weights``). Anny vertices have up to 6
  joints: in a walking pose the 4 largest put garments up to ~2 mm and the body up to ~4.5 mm
  off the project's meshes. ``influences=8`` adds JOINTS_1 / WEIGHTS_1, exact (float32)
  where a viewer reads the second set; three.js reads only the first and renormalises it,
  which is the 4-joint result again.

A skin-aware viewer shows the fitted pose (three.js agrees with glTF's formula to 1e-4 mm).
A reader that ignores skins (trimesh, for one) shows the bind pose: each layer in its
canonical pose at the origin (body and tops in the T-pose, pants and skirt in the A-pose), no
translation. The posed meshes stay in the ``layered_meshes`` npz and the OBJ files. Meshes
moved after posing are carried exactly too (``skin_for_layers(posed=...)``).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from smplicit.body.joints import NUM_JOINTS, SMPL_JOINT_NAMES, SMPL_PARENTS
from smplicit.layered import LAYER_COLORS
from smplicit.render.render import srgb_to_linear as linear_of_srgb

__all__ = [
    "DEFAULT_COLOR",
    "LAYER_COLORS",
    "SkinData",
    "SkinnedLayer",
    "glb_bytes",
    "joint_globals",
    "rgba",
    "skin_for_layers",
    "skinned_vertices",
    "srgb_to_linear",
    "top_weights",
]

DEFAULT_COLOR: tuple[int, int, int] = (180, 180, 180)
"""Colour of a layer that ``LAYER_COLORS`` does not name."""

GENERATOR = "smplicit-pipeline"
_FLOAT, _UINT8, _UINT32 = 5126, 5121, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_RIGID_TOL = 1e-4  # |R^T R - I| of a joint's local rotation: float32 transforms reach 1e-6


# -- skin data ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class SkinnedLayer:
    """One layer's skinning.

    canonical_pose: the pose its vertices are bound in (a key of ``SkinData.inverse_bind``).
    vertices: (V, 3) float32 bind-pose vertices, canonical frame, metres: the GLB's POSITION.
    joints: (V, K) int joint indices, K = 4 or 8 (8 writes JOINTS_1 too).
    weights: (V, K) float weights of those joints, >= 0, rows summing to 1.
    """

    canonical_pose: str
    vertices: np.ndarray
    joints: np.ndarray
    weights: np.ndarray

    def __post_init__(self) -> None:
        v, j, w = (np.asarray(a) for a in (self.vertices, self.joints, self.weights))
        where = f"SkinnedLayer ({self.canonical_pose!r})"
        if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)):
            raise ValueError(f"{where}: vertices must be finite (V, 3), got {v.shape}")
        if (j.shape != w.shape or j.ndim != 2 or j.shape[0] != len(v)
                or j.shape[1] not in (4, 8)):
            raise ValueError(f"{where}: joints and weights must both be ({len(v)}, 4) or "
                             f"({len(v)}, 8), got {j.shape} and {w.shape}")
        out_of_range = j.size and (j.min() < 0 or j.max() >= NUM_JOINTS)
        if not np.issubdtype(j.dtype, np.integer) or out_of_range:
            raise ValueError(f"{where}: joints must be integers in [0, {NUM_JOINTS}), got "
                             f"{j.dtype}" + (f" in [{j.min()}, {j.max()}]" if j.size else ""))
        if w.size and (w.min() < 0 or np.abs(w.sum(1) - 1).max() > 1e-4):
            raise ValueError(f"{where}: weights must be >= 0 with rows summing to 1, got min "
                             f"{w.min():.3g}, row sums in [{w.sum(1).min():.6f}, "
                             f"{w.sum(1).max():.6f}]")
        object.__setattr__(self, "vertices", v.astype(np.float32))
        object.__setattr__(self, "joints", j.astype(np.uint8))
        object.__setattr__(self, "weights", w.astype(np.float32))


@dataclass(frozen=True)
class SkinData:
    """A skeleton posed in the target pose, its bind poses and every layer's skinning.

    joint_globals: (24, 4, 4) float joint global transforms G_j of the target pose, world
        frame, metres (rigid: rotation + translation).
    inverse_bind: canonical pose -> (24, 4, 4) inverse bind matrices inv(G_j^c).
    layers: layer -> its ``SkinnedLayer``.
    """

    joint_globals: np.ndarray
    inverse_bind: dict[str, np.ndarray]
    layers: dict[str, SkinnedLayer] = field(default_factory=dict)

    def __post_init__(self) -> None:
        g = np.asarray(self.joint_globals, np.float64)
        if g.shape != (NUM_JOINTS, 4, 4) or not np.all(np.isfinite(g)):
            raise ValueError(f"SkinData: joint_globals must be finite ({NUM_JOINTS}, 4, 4), "
                             f"got {g.shape}")
        object.__setattr__(self, "joint_globals", g)
        ibm = {}
        for pose, m in self.inverse_bind.items():
            m = np.asarray(m, np.float64)
            if m.shape != (NUM_JOINTS, 4, 4) or not np.all(np.isfinite(m)):
                raise ValueError(f"SkinData: inverse_bind[{pose!r}] must be finite "
                                 f"({NUM_JOINTS}, 4, 4), got {m.shape}")
            ibm[pose] = m
        object.__setattr__(self, "inverse_bind", ibm)
        for name, layer in self.layers.items():
            if layer.canonical_pose not in ibm:
                raise ValueError(f"SkinData: layer {name!r} is bound in pose "
                                 f"{layer.canonical_pose!r}, which has no inverse bind matrices "
                                 f"(poses: {sorted(ibm)})")


def joint_globals(transforms: torch.Tensor | np.ndarray,
                  rest_joints: torch.Tensor | np.ndarray) -> np.ndarray:
    """Joint global transforms G_j of a pose: the joint's frame, placed at its posed position.

    transforms: (24, 4, 4) T-pose-to-pose skinning transforms (``BodyOutput.transforms[b]``).
    rest_joints: (24, 3) joints of the same body in the zero pose, canonical frame, metres.
    Returns (24, 4, 4) float64 ``transforms @ [I | rest_joint]``: T_j maps rest points, G_j
    maps joint-local ones, so G_j^a inv(G_j^b) = T_j^a inv(T_j^b).
    """
    t = np.asarray(transforms, np.float64)
    r = np.asarray(rest_joints, np.float64)
    if t.shape != (NUM_JOINTS, 4, 4) or r.shape != (NUM_JOINTS, 3):
        raise ValueError(f"joint_globals: expected transforms ({NUM_JOINTS}, 4, 4) and "
                         f"rest_joints ({NUM_JOINTS}, 3), got {t.shape} and {r.shape}")
    to_joint = np.tile(np.eye(4), (NUM_JOINTS, 1, 1))
    to_joint[:, :3, 3] = r
    return t @ to_joint


def top_weights(weights: torch.Tensor | np.ndarray, influences: int = 4
                ) -> tuple[np.ndarray, np.ndarray]:
    """The ``influences`` largest weights of each row, renormalised to sum to 1.

    weights: (N, J) float skinning weights. Returns joints (N, influences) uint8 (unused
    slots: joint 0, weight 0, as glTF asks) and weights (N, influences) float32. Ties go to
    the lower joint index, so the result is deterministic.
    """
    w = np.asarray(weights, np.float64)
    if w.ndim != 2 or w.shape[1] > 255 or influences not in (4, 8):
        raise ValueError(f"top_weights: expected (N, J<=255) weights and influences 4 or 8, "
                         f"got {w.shape} and {influences}")
    order = np.argsort(-w, axis=1, kind="stable")[:, :influences]
    top = np.take_along_axis(w, order, 1)
    total = top.sum(1, keepdims=True)
    if len(w) and total.min() <= 0:
        raise ValueError("top_weights: a row has no positive weight")
    top = top / total
    joints = np.where(top > 0, order, 0)
    # float32 rows must still sum to 1: the rounding goes to the largest weight.
    top32 = top.astype(np.float32)
    top32[:, 0] += (1.0 - top32.astype(np.float64).sum(1)).astype(np.float32)
    return joints.astype(np.uint8), top32


def skin_for_layers(body, shape: torch.Tensor, pose: torch.Tensor | None = None,
                    transl: torch.Tensor | None = None,
                    layer_canonical: Mapping[str, tuple[np.ndarray, str]] | None = None,
                    influences: int = 4, body_layer: str | None = "body",
                    posed: Mapping[str, np.ndarray] | None = None) -> SkinData:
    """Skin data of one person by the project's rule (``SMPLicit.pose_mesh``).

    body: a ``BodyModel``; shape (1, S); pose (1, 24, 3) axis-angle or None (T-pose);
    transl (1, 3) metres or None. layer_canonical: layer -> (canonical vertices (V, 3)
    float32 metres, canonical pose ``"t"`` | ``"a"``): each vertex takes the weights of its
    closest body vertex in that pose. Vertices None: the layer is known posed only (a mesh
    read back from ``layered_meshes``), and takes the weights of its closest posed body
    vertex (the same one except in creases: armpits, crotch); ``posed`` must then hold it. body_layer: the name the body's own layer gets (its
    zero-pose vertices, ``body.weights``), None to leave it out. influences: 4 or 8 joints
    per vertex (``top_weights``).
    posed: layer -> its final posed vertices (V, 3) world metres, for layers moved after
        posing (the pipeline's tops-over-bottoms and outline steps): a vertex keeps the
        weights of its canonical vertex and its bind-pose vertex is the posed one pulled back
        through its own blended transform, so a viewer reproduces the posed mesh exactly.
        (Unskinning by nearest vertices instead, ``BodyModel.unskin_points``, lands a few
        percent of a walking person's sleeve vertices on the wrong side of a fold.) The body
        layer may be given too: a backend's pose correctives (SMPL's pose blend shapes, which
        glTF's skinning lacks) are then baked into its bind pose for the fitted pose.
    """
    from smplicit.body.skinning import point_weights

    if shape.dim() != 2 or shape.shape[0] != 1:
        raise ValueError(f"skin_for_layers: one body, shape (1, S); got {tuple(shape.shape)}")
    layer_canonical = dict(layer_canonical or {})
    if body_layer is not None and body_layer in layer_canonical:
        raise ValueError(f"skin_for_layers: {body_layer!r} is the body's own layer; give the "
                         "garments only in layer_canonical")
    kinds = sorted({"t"} | {kind for _, kind in layer_canonical.values()})
    with torch.no_grad():
        rest = body(shape)  # zero pose: the joints G_j^t is placed at
        target = body(shape, pose, transl)
        canonical = {kind: body.canonical(shape, kind) for kind in kinds}
    rest_joints = rest.joints[0]
    globals_ = joint_globals(target.transforms[0], rest_joints)
    posed = dict(posed or {})
    known = set(layer_canonical) | ({body_layer} if body_layer is not None else set())
    unknown = sorted(set(posed) - known)
    if unknown:
        raise ValueError(f"skin_for_layers: posed vertices for {unknown}, which have no "
                         f"canonical vertices (layers: {sorted(known)})")
    inverse_bind = {kind: np.linalg.inv(joint_globals(canonical[kind].transforms[0], rest_joints))
                    for kind in kinds}
    layers: dict[str, SkinnedLayer] = {}
    if body_layer is not None:
        v = canonical["t"].vertices[0].numpy()
        joints, weights = top_weights(body.weights, influences)
        if body_layer in posed:
            v = _pull_back(np.asarray(posed[body_layer]), joints, weights,
                           globals_ @ inverse_bind["t"], body_layer)
        layers[body_layer] = SkinnedLayer("t", v, joints, weights)
    for name, (vertices, kind) in layer_canonical.items():
        if vertices is None:  # only the posed mesh is known: weights of the posed body
            if name not in posed:
                raise ValueError(f"skin_for_layers: layer {name!r} has neither canonical nor "
                                 "posed vertices")
            v, source = np.asarray(posed[name], np.float32), target.vertices
        else:
            v, source = np.asarray(vertices, np.float32), canonical[kind].vertices
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"skin_for_layers: layer {name!r} vertices must be (V, 3), got "
                             f"{v.shape}")
        w = point_weights(torch.from_numpy(v)[None], source, body.weights)[0]
        joints, weights = top_weights(w, influences)
        if name in posed:
            v = _pull_back(np.asarray(posed[name]), joints, weights,
                           globals_ @ inverse_bind[kind], name)
        layers[name] = SkinnedLayer(kind, v, joints, weights)
    return SkinData(globals_, inverse_bind, layers)


def _pull_back(posed: np.ndarray, joints: np.ndarray, weights: np.ndarray,
               joint_matrices: np.ndarray, name: str) -> np.ndarray:
    """Bind-pose vertices (V, 3) float32 that the blend of ``joint_matrices`` (24, 4, 4) by
    ``joints``/``weights`` (V, K) takes onto ``posed`` (V, 3): each vertex's own inverse."""
    if posed.shape != (len(joints), 3) or not np.all(np.isfinite(posed)):
        raise ValueError(f"skin_for_layers: posed[{name!r}] must be finite ({len(joints)}, 3) "
                         f"like its canonical vertices, got {posed.shape}")
    blend = np.einsum("vk,vkij->vij", weights.astype(np.float64), joint_matrices[joints])
    local = np.linalg.solve(blend[:, :3, :3], (posed - blend[:, :3, 3])[..., None])[..., 0]
    return local.astype(np.float32)


def skinned_vertices(skin: SkinData, layer: str,
                     joint_globals_: np.ndarray | None = None) -> np.ndarray:
    """glTF's skinning of one layer: sum_k w_k G_jk inv(G_jk^c) v, for the joints placed at
    ``joint_globals_`` (24, 4, 4) (default the skin's own pose, which gives the layer's
    posed vertices back). Returns (V, 3) float32 world metres: how a viewer, or the editor
    re-posing a reconstruction, moves the layer."""
    bound = skin.layers[layer]
    g = skin.joint_globals if joint_globals_ is None else np.asarray(joint_globals_, np.float64)
    joint_matrices = g @ skin.inverse_bind[bound.canonical_pose]
    blend = np.einsum("vk,vkij->vij", bound.weights.astype(np.float64),
                      joint_matrices[bound.joints.astype(np.int64)])
    v = bound.vertices.astype(np.float64)
    return (np.einsum("vij,vj->vi", blend[:, :3, :3], v) + blend[:, :3, 3]).astype(np.float32)


# -- writing -----------------------------------------------------------------------------------
def rgba(color: Any, where: str = "colour") -> list[int]:
    """sRGB colour as 4 ints 0..255: 3 or 4 ints 0..255, or floats in [0, 1]."""
    c = np.asarray(color, np.float64)
    if c.shape not in ((3,), (4,)) or not np.all(np.isfinite(c)) or c.min() < 0:
        raise ValueError(f"{where}: expected 3 or 4 numbers (0..255, or floats in [0, 1]), "
                         f"got {color!r}")
    if np.issubdtype(np.asarray(color).dtype, np.floating) and c.max() <= 1.0:
        c = c * 255.0
    if c.max() > 255:
        raise ValueError(f"{where}: colour components above 255: {color!r}")
    out = [round(float(x)) for x in c]
    return out + [255] * (4 - len(out))


class _Buffer:
    """The GLB's binary chunk and the bufferViews / accessors that point into it."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.size = 0
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def add(self, array: np.ndarray, component: int, kind: str, target: int | None = None,
            normalized: bool = False, bounds: bool = False) -> int:
        """Append a C-contiguous array as one bufferView + accessor; returns the accessor."""
        data = np.ascontiguousarray(array).tobytes()
        view: dict[str, Any] = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        pad = (-len(data)) % 4  # every view starts 4-aligned (the widest component here)
        self.chunks.append(data + b"\0" * pad)
        self.size += len(data) + pad
        count = len(array) if kind != "SCALAR" else int(np.asarray(array).size)
        accessor: dict[str, Any] = {"bufferView": len(self.views) - 1, "componentType": component,
                                    "count": count, "type": kind}
        if normalized:
            accessor["normalized"] = True
        if bounds and count:
            flat = np.asarray(array).reshape(count, -1)
            cast = float if component == _FLOAT else int
            accessor["min"] = [cast(x) for x in flat.min(0)]
            accessor["max"] = [cast(x) for x in flat.max(0)]
        self.accessors.append(accessor)
        return len(self.accessors) - 1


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


def srgb_to_linear(colors: np.ndarray) -> np.ndarray:
    """sRGB vertex colours -> the linear values glTF's COLOR_0 holds (the image colours of
    ``smplicit.render.vertex_colors`` are sRGB). colors: (V, 3|4) uint8, or floats in [0, 1].
    Returns (V, 3|4) float32; alpha, if any, is left linear as it came."""
    c = np.asarray(colors)
    if c.ndim != 2 or c.shape[1] not in (3, 4):
        raise ValueError(f"srgb_to_linear: expected (V, 3) or (V, 4) colours, got {c.shape}")
    x = c.astype(np.float64) / 255.0 if c.dtype == np.uint8 else c.astype(np.float64)
    rgb = x[:, :3]
    x[:, :3] = linear_of_srgb(rgb)
    return x.astype(np.float32)


def _vertex_colors(colors: Any, count: int, where: str) -> tuple[np.ndarray, int, bool]:
    """COLOR_0 data: uint8 -> normalised uint8 VEC4 (attributes are 4-byte aligned, so RGB
    gets an opaque alpha); float in [0, 1] -> float32 VEC3/VEC4."""
    c = np.asarray(colors)
    if c.ndim != 2 or c.shape != (count, c.shape[1]) or c.shape[1] not in (3, 4):
        raise ValueError(f"{where}: vertex colours must be ({count}, 3) or ({count}, 4), got "
                         f"{c.shape}")
    if c.dtype == np.uint8:
        if c.shape[1] == 3:
            c = np.concatenate([c, np.full((count, 1), 255, np.uint8)], 1)
        return c, _UINT8, True
    if not np.issubdtype(c.dtype, np.floating) or not np.all(np.isfinite(c)) or (
            c.size and (c.min() < 0 or c.max() > 1)):
        raise ValueError(f"{where}: vertex colours must be uint8 or floats in [0, 1], got "
                         f"{c.dtype}" + (f" in [{c.min():.3g}, {c.max():.3g}]" if c.size else ""))
    return c.astype(np.float32), _FLOAT, False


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
    buf = _Buffer()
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
    return _glb(gltf, b"".join(buf.chunks))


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


def _layer_primitive(buf: _Buffer, name: str, mesh: tuple[np.ndarray, np.ndarray],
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
    indices = buf.add(f.astype(np.uint32).reshape(-1), _UINT32, "SCALAR",
                      _ELEMENT_ARRAY_BUFFER, bounds=True)
    attributes = {"POSITION": buf.add(v, _FLOAT, "VEC3", _ARRAY_BUFFER, bounds=True)}
    if vertex_colors is not None:
        data, component, normalized = _vertex_colors(vertex_colors, len(v),
                                                     f"glb_bytes layer {name!r}")
        kind = "VEC4" if data.shape[1] == 4 else "VEC3"
        attributes["COLOR_0"] = buf.add(data, component, kind, _ARRAY_BUFFER, normalized)
    if bound is not None:
        for s in range(bound.joints.shape[1] // 4):
            cols = slice(4 * s, 4 * s + 4)
            attributes[f"JOINTS_{s}"] = buf.add(bound.joints[:, cols], _UINT8, "VEC4",
                                                _ARRAY_BUFFER)
            attributes[f"WEIGHTS_{s}"] = buf.add(bound.weights[:, cols], _FLOAT, "VEC4",
                                                 _ARRAY_BUFFER)
    return attributes, indices


def _skins(buf: _Buffer, skin: SkinData, poses: list[str], first: int) -> list[dict[str, Any]]:
    """One glTF skin per canonical pose in ``poses``, over the joint nodes from ``first``."""
    joints = list(range(first, first + NUM_JOINTS))
    root = first + SMPL_PARENTS.index(-1)
    skins = []
    for pose in poses:
        ibm = skin.inverse_bind[pose].copy()
        ibm[:, 3] = (0.0, 0.0, 0.0, 1.0)  # glTF: the last row must be exactly this
        # glTF matrices are column-major: store each transposed.
        acc = buf.add(ibm.transpose(0, 2, 1).astype(np.float32).reshape(NUM_JOINTS, 16),
                      _FLOAT, "MAT4")
        skins.append({"name": f"bind_{pose}", "inverseBindMatrices": acc,
                      "joints": joints, "skeleton": root,
                      "extras": {"canonical_pose": pose}})
    return skins


def _glb(gltf: dict[str, Any], binary: bytes) -> bytes:
    """The GLB container: header, JSON chunk (space-padded), BIN chunk (zero-padded)."""
    text = json.dumps(gltf, separators=(",", ":"), allow_nan=False).encode("utf-8")
    text += b" " * ((-len(text)) % 4)
    binary += b"\0" * ((-len(binary)) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return (struct.pack("<4sII", b"glTF", 2, total)
            + struct.pack("<I4s", len(text), b"JSON") + text
            + struct.pack("<I4s", len(binary), b"BIN\0") + binary)
