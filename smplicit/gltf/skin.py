"""Skin data of a layered person: the target pose's joint transforms, one set of inverse bind
matrices per canonical pose, each layer's bind-pose vertices and top joint weights (the
package docstring says how this carries the project's skinning rule)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import torch

from smplicit.body.joints import NUM_JOINTS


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
    vertex (the same one except in creases: armpits, crotch); ``posed`` must then hold it.
    body_layer: the name the body's own layer gets (its zero-pose vertices,
    ``body.weights``), None to leave it out. influences: 4 or 8 joints per vertex
    (``top_weights``).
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

