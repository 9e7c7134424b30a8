"""Layer resolution: keep the body inside every garment and outer garments outside inner ones.

Everything is measured against one *reference surface*, the body in a garment's canonical
pose (so that the closest-vertex skinning of ``SMPLicit.pose_mesh`` carries the result into
every pose). A point p is placed by its nearest body vertex s and its *offset*
``(p - s) . n_s`` along that vertex's outward unit normal: negative inside the body, the
distance off the body outside it.

1. Body against a garment: every garment vertex whose offset is under ``clearance`` is moved
   out along ``n_s`` to offset ``clearance`` (``push_outside``); moved vertices are checked
   again against their new nearest body vertex, a few passes, for concave places.
2. Inner against outer garment: ``layer_offsets`` gives, per body vertex, how far the inner
   garment sits off the body there (the largest offset of the inner garment's vertices that
   are nearest to that body vertex, spread over a small radius so that body vertices that
   are denser than the garment's see it too). The outer garment's vertices are then pushed to
   at least ``inner offset + clearance`` (``push_outside`` with a per-body-vertex clearance,
   ``layer_clearance``). Where the inner garment is absent only the body counts.

Layer order, inner to outer (``INNER_LAYERS``): body < upper < coat; body < pants < skirt;
hair and shoes are resolved against the body only. A garment and its inner layers share a
canonical pose (upper and coat: T; pants and skirt: A), so one body serves both.

3. Tops over bottoms (``OVER_LAYERS``): an upper garment or a coat lies over the waistband of
   pants and skirts, never under it. The label schemes say so (upper and coat may hide pants
   and a skirt, not the reverse), and only that order shows the fitted outline: the fit ends
   a top's hem where it sees pants or skirt, while a skirt's waistband runs on, unseen, under
   the top; laid outside, that waistband showed as a band of skirt over the shirt. The two
   sit in different canonical poses, so this is resolved on the posed meshes, over the torso
   and legs only: first each bottom is pulled in under the tops (``pull_under_layers``; the
   part of it under a top is unseen, the top's outline is what the fit saw), down to its own
   floor (the body, a skirt's pants); then the tops are pushed out over what is still in the
   way (``push_over_layers``). Pushing alone bent a coat's hem out over a flared skirt.

Each vertex moves on its own: where an outer shell is pushed as a whole, its two sheets (the
iso-shell's inside and outside) end up on one another; shapes are kept elsewhere.

Pure numpy / scipy functions on arrays (V, 3), canonical frame, metres. Not differentiable:
the nearest-vertex search is discrete and the result is a numpy array (use it on meshes, not
inside an optimisation).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "BOTTOM_LAYERS",
    "INNER_LAYERS",
    "LAYERS",
    "OVER_LAYERS",
    "edge_lengths",
    "layer_clearance",
    "layer_offsets",
    "normal_offsets",
    "pull_under_layers",
    "push_outside",
    "push_over_layers",
    "vertex_normals",
]

LAYERS: tuple[str, ...] = ("body", "upper", "coat", "pants", "skirt", "hair", "shoes")
"""Mesh layers of one person, inner to outer where they overlap: the body, then garments."""

INNER_LAYERS: dict[str, tuple[str, ...]] = {
    "upper": (), "coat": ("upper",), "pants": (), "skirt": ("pants",), "hair": (), "shoes": ()}
"""Garment layer -> the garment layers it must stay outside of (the body is inside all)."""

OVER_LAYERS: dict[str, tuple[str, ...]] = {
    "upper": ("pants", "skirt"), "coat": ("pants", "skirt", "upper")}
"""Garment layer -> layers of the other canonical pose it must lie over, resolved posed (a coat
is checked against its upper garment again: the upper may have moved there)."""
BOTTOM_LAYERS: tuple[str, ...] = ("pants", "skirt")
"""The layers tops lie over, inner first (a skirt is resolved against the moved pants)."""


def _points(name: str, value) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 2 or arr.shape[1] != 3 or not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"{name} must be a float array (N, 3); got {arr.dtype} {arr.shape}")
    return arr


def _surface(surface_vertices, surface_normals) -> tuple[np.ndarray, np.ndarray]:
    verts = _points("surface_vertices", surface_vertices)
    normals = _points("surface_normals", surface_normals)
    if normals.shape != verts.shape:
        raise ValueError(f"surface_normals must match surface_vertices {verts.shape}; got "
                         f"{normals.shape}")
    if len(verts) == 0:
        raise ValueError("surface_vertices is empty: there is no surface to measure against")
    norm = np.linalg.norm(normals.astype(np.float64), axis=1, keepdims=True)  # (M, 1)
    unit = np.divide(normals, norm, out=np.zeros(normals.shape, np.float64), where=norm > 0)
    return verts.astype(np.float64), unit


def vertex_normals(vertices, faces) -> np.ndarray:
    """Area-weighted unit vertex normals of a triangle mesh.

    vertices (V, 3) float, faces (F, 3) int, counter-clockwise seen from outside.
    Returns (V, 3) float64; zero for vertices of no (or only degenerate) face.
    """
    verts = _points("vertices", vertices).astype(np.float64)
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be an int array (F, 3); got {f.dtype} {f.shape}")
    tri = verts[f]  # (F, 3, 3)
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (F, 3), |.| = 2 area
    corner = f.ravel()  # each face's normal goes to its three corners (bincount: no add.at)
    out = np.stack([np.bincount(corner, np.repeat(face_n[:, c], 3), minlength=len(verts))
                    for c in range(3)], 1).astype(np.float64)  # no face: bincount gives ints
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, norm, out=np.zeros_like(out), where=norm > 0)


def edge_lengths(vertices, faces) -> np.ndarray:
    """(3F,) lengths of the face edges of a mesh (each interior edge twice)."""
    verts = _points("vertices", vertices).astype(np.float64)
    tri = verts[np.asarray(faces)]  # (F, 3, 3)
    return np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2).ravel()


def normal_offsets(points, surface_vertices, surface_normals) -> tuple[np.ndarray, np.ndarray]:
    """Nearest surface vertex of each point and the point's offset along its normal.

    points (N, 3); surface_vertices (M, 3) and surface_normals (M, 3) (outward; normalised
    here), same frame. Returns index (N,) int64 into the surface and offset (N,) float64
    ``(p - s) . n_s``: negative inside, positive outside.
    """
    pts = _points("points", points).astype(np.float64)
    verts, unit = _surface(surface_vertices, surface_normals)
    if len(pts) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.float64)
    _, index = cKDTree(verts).query(pts, workers=-1)
    index = np.asarray(index, np.int64)
    offset = np.einsum("ij,ij->i", pts - verts[index], unit[index])
    return index, offset


def push_outside(vertices, surface_vertices, surface_normals, clearance,
                 iterations: int = 16) -> np.ndarray:
    """Move the vertices that are inside a surface, or closer than ``clearance`` outside it,
    out along their nearest surface vertex's normal to offset ``clearance``.

    vertices (N, 3) float; surface_vertices (M, 3), surface_normals (M, 3) outward, same
    frame (metres). clearance: metres, a float or (M,) per surface vertex (then a vertex
    uses its nearest surface vertex's value). iterations: passes; a vertex pushed out along
    one surface vertex's normal can land short of the next one's (concave places: armpits,
    crotch, between foot and ankle), so each further pass re-checks the vertices the last
    one moved (1 = the single literal pass; each pass shrinks the remaining shortfall in a
    concave crease by about half). Returns (N, 3), vertices' dtype; the vertices that are
    already far enough out are returned bit for bit.
    """
    verts_in = _points("vertices", vertices)
    surf, unit = _surface(surface_vertices, surface_normals)
    target = np.asarray(clearance, np.float64)
    if target.ndim not in (0, 1) or (target.ndim == 1 and target.shape != (len(surf),)):
        raise ValueError(f"clearance must be a float or ({len(surf)},) per surface vertex; got "
                         f"shape {target.shape}")
    if not np.all(np.isfinite(target)):
        raise ValueError("clearance must be finite")
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1; got {iterations}")
    out = verts_in.copy()
    if len(out) == 0:
        return out
    tree = cKDTree(surf)
    work = verts_in.astype(np.float64)  # (N, 3)
    moved = np.zeros(len(work), bool)
    active = np.arange(len(work))
    for _ in range(iterations):
        _, index = tree.query(work[active], workers=-1)
        offset = np.einsum("ij,ij->i", work[active] - surf[index], unit[index])
        shortfall = (target[index] if target.ndim else target) - offset  # (n,)
        short = shortfall > 0
        if not short.any():
            break
        active = active[short]
        work[active] += shortfall[short, None] * unit[index[short]]
        moved[active] = True
    out[moved] = work[moved].astype(out.dtype)
    return out


def layer_offsets(surface_vertices, surface_normals, layer_vertices,
                  spread: float = 0.0) -> np.ndarray:
    """How far a layer sits off the surface, per surface vertex.

    surface_vertices (M, 3), surface_normals (M, 3) outward; layer_vertices (N, 3), same
    frame, metres. Each layer vertex is given to its nearest surface vertex; a surface
    vertex's value is the largest offset of its layer vertices, then the largest over the
    surface vertices within ``spread`` metres (so a coarse layer over a dense surface leaves
    no gaps). Returns (M,) float64 metres, ``-inf`` where no layer vertex is near.
    """
    surf, unit = _surface(surface_vertices, surface_normals)
    if not spread >= 0:
        raise ValueError(f"spread must be >= 0 metres; got {spread}")
    offsets = np.full(len(surf), -np.inf)
    index, offset = normal_offsets(layer_vertices, surf, unit)
    np.maximum.at(offsets, index, offset)
    return _spread_over(offsets, surf, spread, np.maximum)


def _spread_over(values: np.ndarray, surf: np.ndarray, spread: float, ufunc) -> np.ndarray:
    """(M,) per-surface-vertex values, each replaced by ``ufunc`` (np.maximum or np.minimum)
    of itself and the values of the surface vertices within ``spread`` metres."""
    if spread <= 0:
        return values
    pairs = cKDTree(surf).query_pairs(spread, output_type="ndarray")  # (P, 2)
    out = values.copy()
    ufunc.at(out, pairs[:, 0], values[pairs[:, 1]])
    ufunc.at(out, pairs[:, 1], values[pairs[:, 0]])
    return out


def layer_clearance(surface_vertices, surface_normals, inner_layers: Sequence,
                    clearance: float, spreads: Sequence[float] | None = None) -> np.ndarray:
    """Per-surface-vertex clearance of a garment that must lie outside the body (the surface)
    and outside every one of ``inner_layers``: ``clearance + max(0, inner offsets)``.

    inner_layers: vertex arrays (N_i, 3) of the already resolved inner garments, same frame.
    spreads: ``layer_offsets`` spread of each inner layer (metres; default 0).
    Returns (M,) float64 metres, for ``push_outside``.
    """
    spreads = _checked_spreads(clearance, inner_layers, spreads, "inner")
    surf = _points("surface_vertices", surface_vertices)
    inner = np.zeros(len(surf))
    for layer, spread in zip(inner_layers, spreads):
        if len(layer):
            inner = np.maximum(inner, layer_offsets(surf, surface_normals, layer, spread))
    return clearance + inner


def push_over_layers(vertices, body_vertices, body_normals, region, inner_layers,
                     clearance: float, spreads: Sequence[float] | None = None) -> np.ndarray:
    """Move a posed garment's vertices out over posed inner layers, where both lie over
    ``region`` of the body (step 3 of the module doc).

    vertices (N, 3): the outer garment; body_vertices, body_normals (M, 3): the posed body,
    same frame, metres; region (M,) bool: the body vertices compared (torso and legs: a
    sleeve beside the hip, or a hand resting on a skirt, is left alone); inner_layers: vertex
    arrays (N_i, 3). Only vertices whose nearest body vertex is in ``region`` move, and only
    where an inner layer lies under them (there, to ``clearance`` outside its largest
    offset); elsewhere they are returned bit for bit. spreads: as in ``layer_clearance``.
    Returns (N, 3), vertices' dtype.
    """
    verts, posed = _posed_setup(vertices, body_vertices, body_normals, region, inner_layers,
                                spreads, clearance, "inner")
    out = verts.copy()
    if posed is None:
        return out
    surf, surf_unit, movable = posed.surf, posed.unit, posed.movable
    inner = np.full(len(surf), -np.inf)
    for layer, spread in zip(inner_layers, posed.spreads):
        over = _over_region(layer, posed, "inner layer")
        if len(over):
            inner = np.maximum(inner, layer_offsets(surf, surf_unit, over, spread))
    if not np.isfinite(inner).any() or len(movable) == 0:
        return out
    # No inner layer under a surface vertex: a target no vertex falls short of.
    target = np.where(np.isfinite(inner), clearance + np.maximum(inner, 0.0), -1.0)
    out[movable] = push_outside(verts[movable], surf, surf_unit, target)
    return out


def pull_under_layers(vertices, body_vertices, body_normals, region, outer_layers,
                      clearance: float, floor=None,
                      spreads: Sequence[float] | None = None) -> np.ndarray:
    """Move a posed garment's vertices in, under posed outer layers, where both lie over
    ``region`` of the body: to ``clearance`` inside the outer layers' lowest offset there, but
    not below ``floor``.

    vertices (N, 3): the inner garment; body_vertices, body_normals (M, 3), region (M,) bool:
    as in ``push_over_layers``; outer_layers: vertex arrays (N_i, 3); floor: metres off the
    body, a float or (region.sum(),) per region vertex (default ``clearance``: the body stays
    inside). Vertices not over the region, or not under an outer layer, are returned bit for
    bit. Returns (N, 3), vertices' dtype.
    """
    verts, posed = _posed_setup(vertices, body_vertices, body_normals, region, outer_layers,
                                spreads, clearance, "outer")
    out = verts.copy()
    if posed is None:
        return out
    surf, surf_unit, movable = posed.surf, posed.unit, posed.movable
    floor = np.asarray(clearance if floor is None else floor, np.float64)
    if floor.ndim not in (0, 1) or (floor.ndim == 1 and floor.shape != (len(surf),)):
        raise ValueError(f"floor must be a float or ({len(surf)},) per region vertex; got "
                         f"shape {floor.shape}")
    floor = np.broadcast_to(floor, (len(surf),))
    lowest = np.full(len(surf), np.inf)
    for layer, spread in zip(outer_layers, posed.spreads):
        over = _over_region(layer, posed, "outer layer")
        if len(over) == 0:
            continue
        index, offset = normal_offsets(over, surf, surf_unit)
        low = np.full(len(surf), np.inf)
        np.minimum.at(low, index, offset)
        lowest = np.minimum(lowest, _spread_over(low, surf, spread, np.minimum))
    if len(movable) == 0 or not np.isfinite(lowest).any():
        return out
    index, offset = normal_offsets(verts[movable], surf, surf_unit)
    target = np.maximum(lowest[index] - clearance, floor[index])
    excess = offset - target
    move = np.isfinite(target) & (excess > 0)
    if move.any():
        work = verts[movable[move]].astype(np.float64)
        work -= excess[move, None] * surf_unit[index[move]]
        out[movable[move]] = work.astype(out.dtype)
    return out


def _checked_spreads(clearance: float, layers: Sequence, spreads: Sequence[float] | None,
                     kind: str) -> list[float]:
    """``clearance`` checked, and one spread per layer (default 0)."""
    if not (np.isfinite(clearance) and clearance >= 0):
        raise ValueError(f"clearance must be >= 0 metres; got {clearance}")
    spreads = [0.0] * len(layers) if spreads is None else list(spreads)
    if len(spreads) != len(layers):
        raise ValueError(f"one spread per {kind} layer: {len(layers)} layers, "
                         f"{len(spreads)} spreads")
    return spreads


@dataclass
class _PosedRegion:
    """What ``push_over_layers`` and ``pull_under_layers`` share: the body's region."""

    region: np.ndarray  # (M,) bool
    tree: cKDTree  # over all the body's vertices
    surf: np.ndarray  # (R, 3) the region's body vertices
    unit: np.ndarray  # (R, 3) their unit normals
    movable: np.ndarray  # indices of the garment's vertices whose nearest body vertex is in it
    spreads: list[float]  # one per layer


def _posed_setup(vertices, body_vertices, body_normals, region, layers, spreads, clearance,
                 kind: str) -> tuple[np.ndarray, _PosedRegion | None]:
    """Checked arguments of ``push_over_layers`` / ``pull_under_layers``: the vertices, and
    the region (None when there are no vertices or the region is empty: nothing moves)."""
    verts = _points("vertices", vertices)
    body, unit = _surface(body_vertices, body_normals)
    region = np.asarray(region, bool)
    if region.shape != (len(body),):
        raise ValueError(f"region must be ({len(body)},) bool; got shape {region.shape}")
    spreads = _checked_spreads(clearance, layers, spreads, kind)
    if len(verts) == 0 or not region.any():
        return verts, None
    tree = cKDTree(body)
    movable = np.flatnonzero(region[tree.query(verts, workers=-1)[1]])
    return verts, _PosedRegion(region, tree, body[region], unit[region], movable, spreads)


def _over_region(layer, posed: _PosedRegion, what: str) -> np.ndarray:
    """The vertices (n, 3) of a layer whose nearest body vertex is in the region."""
    layer = _points(what, layer)
    if len(layer) == 0:
        return layer
    return layer[posed.region[posed.tree.query(layer, workers=-1)[1]]]
