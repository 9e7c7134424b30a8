"""Meshing an unsigned distance field (UDF) with narrow-band octree refinement.

An unsigned distance field has no inside: its zero set is the surface itself, where the
field has a kink and no sign change, so marching cubes cannot extract level 0. Like
SMPLicit, we mesh the level set ``udf = iso`` at a small ``iso > 0``: a thin closed shell of
half-thickness ``iso`` (in the field's units) around the garment, two sheets back to back
for an open surface. The shell's faces are wound so normals point to increasing UDF, i.e.
out of the shell (the official code gets the same by meshing -100 * udf and flipping faces).

Only cells that can hold the iso level are evaluated. The grid has ``resolution`` cells per
axis over ``[box_min, box_max]`` (``resolution + 1`` samples per axis). It starts with a
``coarse``-cell grid and halves the cells that may contain the surface until the full
resolution; a cell of half-diagonal h is certified empty when every corner value is above
``iso + band_margin * lipschitz * h``, which is exact for an L-Lipschitz field (a metric
UDF has L = 1 per length unit; the SMPLicit network about ``UDF_UNITS_PER_METRE`` per
metre, so give it a margin > 1). Samples never evaluated hold a 'far' value above iso, so
they produce no faces. Evaluated points grow with the surface area, not resolution^3; the
value grid itself is dense, (resolution + 1)^3 float32.

Two limits to keep in mind. (1) For an exact UDF the shell is seen only where a sample falls
inside it, so iso must exceed about half the grid spacing (the official levels, ~1e-3
network units, work because the trained decoder stays below them over a band several mm
thick). (2) A field truncated at distance T (the decoder's targets are clamped at 10 mm)
certifies nothing about cells larger than T, so the exact band then refines nearly
everything; ``truncation`` + ``dilate`` is the fast heuristic for that case (see ``UDFMeshing``).

The meshing is not differentiable (marching cubes); the result holds numpy arrays.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from scipy import ndimage, sparse
from scipy.sparse.csgraph import connected_components
from skimage import measure

from smplicit.geometry.surfaces import point_to_surface_mm

DEFAULT_ISO_METRES = 0.004
"""Default iso level for a metric UDF in metres: a 4 mm half-thickness shell."""
DEFAULT_CHUNK = 65536
"""Points per ``udf_fn`` call."""

OFFICIAL_ISO_NETWORK_UNITS = {
    "upper": 0.00055,
    "pants": 0.0008,
    "skirt": 0.0005,
    "hair": 0.02,
    "shoes": 0.0004,
}
"""The official per-garment levels, in decoder output units (official ``thresh_occupancy``
applies to -100 * output: -0.055 for upper -> 0.00055)."""

_SHEET_PROBES = 512
"""Vertices per component whose median distance decides ``sheets_along_largest``."""

_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # (8, 3)
_CHILD_VERTS = np.array([[i, j, k] for i in (0, 1, 2) for j in (0, 1, 2) for k in (0, 1, 2)])


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class MeshResult:
    """A triangle mesh extracted from a field."""

    vertices: np.ndarray
    """(V, 3) float32, the field's frame and length units (canonical frame, metres)."""
    faces: np.ndarray
    """(F, 3) int64 vertex indices; counter-clockwise seen from where the normal points."""
    num_evaluated: int = 0
    """Number of points at which the field was evaluated to build this mesh."""

    def to_trimesh(self):
        """A ``trimesh.Trimesh`` (no processing, so vertices and faces stay as they are)."""
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def _empty_mesh(num_evaluated: int) -> MeshResult:
    return MeshResult(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), num_evaluated)


def _as_box(name: str, value) -> np.ndarray:
    box = np.asarray(value, dtype=np.float64)
    if box.shape != (3,):
        raise ValueError(f"{name} must have shape (3,); got {box.shape}")
    return box


def _check_args(box_min, box_max, resolution: int, coarse: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = _as_box("box_min", box_min), _as_box("box_max", box_max)
    if not np.all(hi > lo):
        raise ValueError(f"box_max must exceed box_min on every axis; got {lo} .. {hi}")
    if coarse < 1 or resolution < coarse or resolution % coarse:
        raise ValueError(
            f"resolution must be a multiple of coarse >= 1; got resolution={resolution}, "
            f"coarse={coarse}"
        )
    ratio = resolution // coarse
    if ratio & (ratio - 1):
        raise ValueError(
            f"resolution / coarse must be a power of two; got {resolution} / {coarse} = {ratio}"
        )
    return lo, hi


@dataclass(frozen=True)
class UDFMeshing:
    """Configures ``mesh_udf`` (and its reference ``mesh_udf_dense``, which reads only the
    grid, the level, ``chunk_size`` and the clean-up fields)."""

    resolution: int = 128
    """Cells per axis of the finest grid; for the band a power-of-two multiple of ``coarse``."""
    iso: float = DEFAULT_ISO_METRES
    """The level meshed, > 0, in the field's units."""
    coarse: int = 32
    """Cells per axis of the band's first, dense, evaluation."""
    lipschitz: float = 1.0
    """Bound on the field's slope, field units per length unit (1 for a metric UDF)."""
    band_margin: float = 1.0
    """Safety factor on the refinement band (1 is exact for a true L-Lipschitz field; use
    more for a learned field)."""
    truncation: float | None = None
    """For a truncated field (the SMPLicit decoder saturates near ``UDF_CUTOFF``), the value
    at and above which a sample only says "far": a cell whose corners are all >= truncation
    is taken as empty, like the official octree's "all corners agree" rule. A heuristic (a
    surface that misses every corner of a coarse cell by more than the truncation distance
    is lost); None uses the Lipschitz band only, which on a truncated field refines nearly
    everywhere."""
    dilate: int | tuple[int, ...] = 0
    """Also refine the cells within this many cells (26-neighbourhood) of a cell that may
    hold the surface, at every level: recovers surface the truncation rule misses next to
    surface it finds (0 = off; 2 reproduced the dense mesh of a 10 mm-clamped T-shirt at
    128^3 with coarse=32, 1 did not). A tuple gives the rings per level, coarsest first, its
    last value repeating: (2, 0) dilates only the first level."""
    chunk_size: int = DEFAULT_CHUNK
    """Points per ``udf_fn`` call."""
    min_component_ratio: float = 0.05
    """Connected components with fewer faces than this fraction of the largest component's
    are dropped (0 keeps all)."""
    smooth_iterations: int = 0
    """Umbrella Laplacian smoothing steps (0 = none)."""
    smooth_lambda: float = 0.5
    """Step of each smoothing iteration (``laplacian_smooth``)."""
    track: bool = True
    """Refine the last level by surface tracking (``_track_below``) instead of every child
    of every candidate cell: the mesh of the dense grid on every shell component the coarser
    levels saw, without rings (on the shipped garments 36-67 % fewer evaluations than the
    untracked band with the rings it needed)."""

    @property
    def rings(self) -> tuple[int, ...]:
        """``dilate`` as a tuple of rings per level."""
        return (self.dilate,) if isinstance(self.dilate, int) else tuple(self.dilate)


def mesh_udf(
    udf_fn: Callable[[torch.Tensor], torch.Tensor],
    box_min,
    box_max,
    cfg: UDFMeshing = UDFMeshing(),
) -> MeshResult:
    """Mesh the level set ``udf = cfg.iso`` of an unsigned distance field (see the module doc).

    udf_fn: points (n, 3) float32 torch -> (n,) distances (torch or numpy), n <= chunk_size;
        called under ``torch.inference_mode``.
    box_min, box_max: (3,) corners of the meshing box, in the field's frame and length units.
    Returns a MeshResult; empty (0 vertices) when the field never goes below iso.
    """
    lo, hi = _check_args(box_min, box_max, cfg.resolution, cfg.coarse)
    _check_level(cfg)
    if cfg.chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1; got {cfg.chunk_size}")
    if cfg.truncation is not None and not cfg.truncation > cfg.iso:
        raise ValueError(f"truncation must exceed iso = {cfg.iso}; got {cfg.truncation}")
    if not cfg.rings or min(cfg.rings) < 0:
        raise ValueError(f"dilate must be >= 0, or a non-empty tuple of such; got {cfg.rings}")
    values, num_evaluated = _narrow_band_values(udf_fn, lo, hi, cfg)
    return _mesh_from_grid(values, lo, hi, cfg, num_evaluated)


def mesh_udf_dense(
    udf_fn: Callable[[torch.Tensor], torch.Tensor],
    box_min,
    box_max,
    cfg: UDFMeshing = UDFMeshing(),
) -> MeshResult:
    """Reference for ``mesh_udf``: the same extraction from every one of (resolution + 1)^3
    samples. Same arguments (the band's fields unused) and result."""
    lo, hi = _check_args(box_min, box_max, cfg.resolution, 1)
    _check_level(cfg)
    s = cfg.resolution + 1
    idx = np.indices((s, s, s)).reshape(3, -1).T  # (s^3, 3)
    spacing = (hi - lo) / cfg.resolution
    values = _evaluate(udf_fn, idx, lo, spacing, cfg.chunk_size).reshape(s, s, s)
    return _mesh_from_grid(values, lo, hi, cfg, idx.shape[0])


def _check_level(cfg: UDFMeshing) -> None:
    if not cfg.iso > 0:
        raise ValueError(f"iso must be > 0 for an unsigned field; got {cfg.iso}")


def _evaluate(udf_fn, idx: np.ndarray, lo: np.ndarray, spacing: np.ndarray, chunk_size: int):
    """Field values (n,) float32 at integer grid indices idx (n, 3)."""
    points = torch.from_numpy((lo + idx * spacing).astype(np.float32))  # (n, 3)
    out = np.empty(len(points), np.float32)
    with torch.inference_mode():
        for s in range(0, len(points), chunk_size):
            chunk = points[s : s + chunk_size]
            d = udf_fn(chunk)
            d = d.detach().cpu().numpy() if isinstance(d, torch.Tensor) else np.asarray(d)
            if d.shape != (len(chunk),):
                raise ValueError(
                    f"udf_fn must map ({len(chunk)}, 3) points to ({len(chunk)},); got {d.shape}"
                )
            out[s : s + len(chunk)] = d
    return out


def _narrow_band_values(udf_fn, lo: np.ndarray, hi: np.ndarray, cfg: UDFMeshing):
    """Dense (R+1)^3 float32 grid: true values near the surface, 'far' elsewhere; and the
    number of samples evaluated."""
    resolution, iso, coarse, truncation = cfg.resolution, cfg.iso, cfg.coarse, cfg.truncation
    slope, dilate, chunk_size = cfg.lipschitz * cfg.band_margin, cfg.rings, cfg.chunk_size
    size = resolution + 1
    spacing = (hi - lo) / resolution  # (3,) length per cell
    far = np.float32(iso + 1e3 * (1.0 + abs(iso)))
    values = np.full((size, size, size), far, np.float32)
    known = np.zeros((size, size, size), bool)
    stamp = np.empty(size**3, np.int32)  # scratch for de-duplicating flat indices

    def evaluate_new(idx: np.ndarray) -> np.ndarray:
        """Evaluate the not yet known grid samples among idx (n, 3); returns them (m, 3)."""
        flat = np.ravel_multi_index(idx.T, known.shape)
        flat = flat[~known.ravel()[flat]]
        order = np.arange(len(flat), dtype=np.int32)
        stamp[flat] = order  # of repeated indices one write wins, whichever it is
        new = np.stack(np.unravel_index(flat[stamp[flat] == order], known.shape),
                       1)  # (m, 3), each sample once
        values[new[:, 0], new[:, 1], new[:, 2]] = _evaluate(udf_fn, new, lo, spacing, chunk_size)
        known[new[:, 0], new[:, 1], new[:, 2]] = True
        return new

    # 1. The coarse grid, everywhere.
    step = resolution // coarse
    axis = np.arange(0, resolution + 1, step)
    origins = np.stack(np.meshgrid(axis[:-1], axis[:-1], axis[:-1], indexing="ij"), -1)
    origins = origins.reshape(-1, 3)  # (coarse^3, 3) cell origins, grid indices
    count = len(evaluate_new(np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1)
                             .reshape(-1, 3)))

    # 2. Halve the cells that may hold the iso level, down to cells of two (or, without
    #    tracking, one) grid steps.
    last = 2 if cfg.track else 1
    level = 0
    while step > last:
        corners = origins[:, None, :] + step * _CORNERS[None]  # (M, 8, 3)
        corner_min = values[corners[..., 0], corners[..., 1], corners[..., 2]].min(axis=1)
        half_diagonal = 0.5 * step * float(np.linalg.norm(spacing))
        may_hold = corner_min <= iso + slope * half_diagonal
        if truncation is not None:
            may_hold &= corner_min < truncation
        origins = origins[may_hold]  # (M', 3)
        rings = dilate[min(level, len(dilate) - 1)]
        level += 1
        if rings > 0 and len(origins):
            cells = np.zeros((resolution // step,) * 3, bool)
            cells[tuple((origins // step).T)] = True
            cells = ndimage.binary_dilation(cells, np.ones((3, 3, 3), bool), iterations=rings)
            origins = np.argwhere(cells) * step
        if len(origins) == 0:
            return values, count
        half = step // 2
        count += len(evaluate_new((origins[:, None, :] + half * _CHILD_VERTS[None])
                                  .reshape(-1, 3)))
        origins = (origins[:, None, :] + half * _CORNERS[None]).reshape(-1, 3)  # children
        step = half
    if step == 1:
        return values, count

    # 3. The last level by surface tracking: evaluate the centre of every cell that may still
    #    hold the level, then every single cell that touches a sample below it.
    corners = origins[:, None, :] + step * _CORNERS[None]
    corner_min = values[corners[..., 0], corners[..., 1], corners[..., 2]].min(axis=1)
    may_hold = corner_min <= iso + slope * 0.5 * step * float(np.linalg.norm(spacing))
    if truncation is not None:
        may_hold &= corner_min < truncation
    count += len(evaluate_new(origins[may_hold] + 1))
    count += _track_below(values, known, evaluate_new, iso, resolution)
    return values, count


def _track_below(values, known, evaluate_new, iso, resolution) -> int:
    """Evaluate every unit cell that touches a known sample below ``iso``, until no such cell
    is left unevaluated: afterwards every cell that marching cubes can see crossing the level
    has all eight corners evaluated, so the mesh equals the dense grid's on every shell
    component the known samples reach. Returns the number of new evaluations."""
    count = 0
    cells_shape = (resolution,) * 3
    visited = np.zeros(resolution**3, bool)  # cells by flat origin
    frontier = np.argwhere(known & (values < iso))  # (n, 3) samples
    while len(frontier):
        cells = (frontier[:, None, :] - _CORNERS[None]).reshape(-1, 3)  # 8 cells per sample
        cells = cells[((cells >= 0) & (cells < resolution)).all(axis=1)]
        flat = np.unique(np.ravel_multi_index(cells.T, cells_shape))
        flat = flat[~visited[flat]]
        if len(flat) == 0:
            break
        visited[flat] = True
        cells = np.stack(np.unravel_index(flat, cells_shape), 1)
        new = evaluate_new((cells[:, None, :] + _CORNERS[None]).reshape(-1, 3))
        count += len(new)
        frontier = new[values[new[:, 0], new[:, 1], new[:, 2]] < iso]
    return count


def _mesh_from_grid(values, lo, hi, cfg: UDFMeshing, num_evaluated: int) -> MeshResult:
    """Marching cubes of the grid values (R+1)^3 at ``cfg.iso``, then the clean-up."""
    iso = cfg.iso
    if not values.min() < iso < values.max():  # no crossing: nothing to mesh
        return _empty_mesh(num_evaluated)
    spacing = (hi - lo) / (np.array(values.shape) - 1)
    # skimage winds faces so that normals point to increasing values: out of the shell.
    verts, faces, _, _ = measure.marching_cubes(values, level=iso, spacing=tuple(spacing))
    verts = verts + lo
    faces = faces.astype(np.int64)
    verts, faces = drop_small_components(verts, faces, cfg.min_component_ratio)
    if cfg.smooth_iterations > 0:
        verts = laplacian_smooth(verts, faces, cfg.smooth_iterations, cfg.smooth_lambda)
    return MeshResult(verts.astype(np.float32), faces, num_evaluated)


def vertex_adjacency(num_verts: int, faces: np.ndarray) -> sparse.csr_matrix:
    """(V, V) csr matrix, 1 where two vertices share an edge of ``faces`` (F, 3)."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])  # (3F, 2)
    rows = np.concatenate([edges[:, 0], edges[:, 1]])
    cols = np.concatenate([edges[:, 1], edges[:, 0]])
    adj = sparse.coo_matrix((np.ones(len(rows), np.float32), (rows, cols)), (num_verts,) * 2)
    adj = adj.tocsr()
    adj.data[:] = 1.0  # duplicate edges summed to > 1: one neighbour each
    return adj


def face_components(faces: np.ndarray, num_verts: int) -> tuple[int, np.ndarray]:
    """Connected components of a mesh: (how many, counting unreferenced vertices as their
    own; (F,) component label of every face of ``faces`` (F, 3))."""
    count, labels = connected_components(vertex_adjacency(num_verts, faces), directed=False)
    return int(count), labels[faces[:, 0]]


def drop_small_components(
    verts: np.ndarray, faces: np.ndarray, min_ratio: float
) -> tuple[np.ndarray, np.ndarray]:
    """Keep the connected components with >= min_ratio times the largest one's face count.

    verts (V, 3), faces (F, 3) int64 -> (V', 3), (F', 3) int64, unreferenced vertices removed.
    """
    if len(faces) == 0 or min_ratio <= 0:
        return verts, faces
    face_labels = face_components(faces, len(verts))[1]
    face_counts = np.bincount(face_labels)
    keep_faces = face_counts[face_labels] >= min_ratio * face_counts.max()
    return _keep_faces(verts, faces, keep_faces)


def sheets_along_largest(
    verts: np.ndarray, faces: np.ndarray, gap: float, face_labels: np.ndarray | None = None,
    skip: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Which connected components lie along the largest one: the nested sheets of a shell.

    The iso-shell of a closed surface (a shoe whose opening the field closes) is two sheets,
    ~2 iso apart, that share no vertex: one surface, two components. A component whose median
    vertex lies within ``gap`` (the field's length units) of the largest component's surface
    is a sheet of it. verts (V, 3), faces (F, 3) -> (F,) component label of every face and a
    bool per component: True for the largest and the sheets along it. ``face_labels`` (F,)
    may pass the labels already computed; components where ``skip`` (per component) is True
    are not measured (False for them).
    """
    if face_labels is None:
        face_labels = face_components(faces, len(verts))[1]
    counts = np.bincount(face_labels)
    main = int(counts.argmax())
    along = np.zeros(len(counts), bool)
    along[main] = True
    others = np.flatnonzero((counts > 0) & ~along & (True if skip is None else ~skip))
    if len(others):
        vert_label = np.full(len(verts), -1)
        vert_label[faces.ravel()] = np.repeat(face_labels, 3)
        idx = np.flatnonzero(np.isin(vert_label, others))
        idx = idx[np.argsort(vert_label[idx], kind="stable")]  # grouped as ``others``
        sizes = np.bincount(vert_label[idx], minlength=len(counts))[others]
        # A median needs only a few hundred vertices of a component: every k-th one.
        probes = [members[:: max(len(members) // _SHEET_PROBES, 1)]
                  for members in np.split(idx, np.cumsum(sizes)[:-1])]
        dist = point_to_surface_mm(verts[np.concatenate(probes)], verts,
                                   faces[face_labels == main]) / 1000
        ends = np.cumsum([len(p) for p in probes])
        for c, d in zip(others, np.split(dist, ends[:-1]), strict=True):
            along[c] = np.median(d) < gap
    return face_labels, along


def drop_nested_sheets(
    verts: np.ndarray, faces: np.ndarray, gap: float, min_ratio: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Drop the components lying along the largest one (``sheets_along_largest``), and with
    ``min_ratio`` > 0 those ``drop_small_components`` drops, from one labelling.

    Once the shell is projected onto the surface its two sheets coincide: the second one is a
    duplicate of surface the mesh already has (it z-fights in renders and makes one garment
    two components). verts (V, 3), faces (F, 3) -> (V', 3), (F', 3), unreferenced vertices
    removed.
    """
    if len(faces) == 0:
        return verts, faces
    face_labels = face_components(faces, len(verts))[1]
    counts = np.bincount(face_labels)
    small = counts < min_ratio * counts.max()
    _, along = sheets_along_largest(verts, faces, gap, face_labels, skip=small)
    main = int(counts.argmax())
    keep = ~(along | small)[face_labels] | (face_labels == main)
    return _keep_faces(verts, faces, keep)


def _keep_faces(verts: np.ndarray, faces: np.ndarray, keep: np.ndarray):
    faces = faces[keep]
    mark = np.zeros(len(verts), bool)
    mark[faces.ravel()] = True
    used = np.flatnonzero(mark)  # sorted, as np.unique would give, without sorting
    remap = np.full(len(verts), -1, np.int64)
    remap[used] = np.arange(len(used))
    return verts[used], remap[faces]


def laplacian_smooth(
    verts: np.ndarray, faces: np.ndarray, iterations: int, lamb: float = 0.5
) -> np.ndarray:
    """Umbrella Laplacian smoothing: v <- v + lamb * (mean of neighbours - v), repeated.

    verts (V, 3), faces (F, 3) -> (V, 3) float64. Shrinks slightly, like trimesh's
    ``filter_laplacian`` that the official code applies.
    """
    adj = vertex_adjacency(len(verts), faces)
    degree = np.asarray(adj.sum(axis=1)).ravel()
    mean_op = sparse.diags(1.0 / np.maximum(degree, 1.0)) @ adj
    v = np.asarray(verts, dtype=np.float64)
    for _ in range(iterations):
        v = v + lamb * (mean_op @ v - v)
    return v


def mirror_x(mesh: MeshResult) -> MeshResult:
    """Mirror a mesh through the plane x = 0 (the right shoe from the left one, as in the
    paper), reversing the face winding so normals still point outward."""
    vertices = mesh.vertices * np.array([-1.0, 1.0, 1.0], dtype=mesh.vertices.dtype)
    return MeshResult(vertices, mesh.faces[:, ::-1].copy(), mesh.num_evaluated)
