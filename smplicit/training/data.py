"""Training data for one garment cluster: procedural garments on random bodies, with
unsigned-distance samples.

Per garment: the K cluster vertices of its body (for P_beta), its body-occlusion image U, and
M points with their true unsigned distance to the garment surface (open3d's exact
point-to-triangle distance), clipped at the 10 mm cut-off and stored in network units.
Points: a fraction uniform in the cluster's box, the rest Gaussian around surface samples at a
fine and a coarse sigma (fine sampling near the surface matters most).

A user's own garments (canonical-pose meshes with their body shape) enter through
:func:`samples_from_meshes`; the folder format is in :func:`load_garment_folder`.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from smplicit.body import BodyModel, random_shape
from smplicit.core.clusters import ClusterSpec, cluster_box
from smplicit.core.cut_encoder import OcclusionImager
from smplicit.core.network import UDF_CUTOFF, UDF_UNITS_PER_METRE


@dataclass(frozen=True)
class SamplingConfig:
    """How UDF samples are drawn around each garment."""

    points_per_garment: int = 16384
    """Points stored per garment."""
    uniform_fraction: float = 0.2
    """Fraction of points uniform in the cluster's box."""
    fine_fraction: float = 0.45
    """Fraction of points around the surface at ``fine_sigma``."""
    fine_sigma: float = 0.002
    """Std of the fine near-surface offsets, metres."""
    coarse_sigma: float = 0.01
    """Std of the remaining near-surface offsets, metres."""
    body_fraction: float = 0.0
    """Fraction of points around the body surface of the cluster's region (``body_sigma``),
    taken from the coarse share: where a garment may be absent (a sleeveless top's arms) they
    are the only samples saying "no surface here". 0 is the original recipe; the shipped
    weights use 0.15 or 0.25 (``TrainConfig.body_fraction``, docs/garment_models.md)."""
    body_sigma: float = 0.015
    """Std of the offsets around the body surface, metres."""
    probe_fraction: float = 0.0
    """Fraction of points around the surfaces of *other* garments of the cluster on the same
    body (``probe_sigma``), taken from the coarse share. A thin spurious sheet (long hair on a
    short cut, a hem below the true one) fills a tiny share of the box, so uniform points
    hardly see it; points where other garments of the cluster have surface do. 0 is the
    original recipe; the shipped hair, skirt and upper weights use 0.15
    (``TrainConfig.probe_fraction``)."""
    probe_sigma: float = 0.004
    """Std of the offsets around the probe surfaces, metres."""
    opening_fraction: float = 0.0
    """Fraction of the points of a garment with an opening (an open jacket's front) drawn
    around the part of its closed twin that the opening removes (``opening_points``, offsets
    at ``probe_sigma``), taken from the fine share. The open front is a strip of a few cm
    where the garment has no surface and every closed garment of the cluster has: without
    these points the decoder closed it for training codes too (12.4 % of the samples inside
    the gaps had a field under the meshing level). 0 is the original recipe."""


@dataclass
class GarmentSamples:
    """Stacked training samples of G garments (numpy, float32).

    cluster_verts (G, K, 3); occlusion (G, 2, R, R); points (G, M, 3) canonical metres;
    udf (G, M) network units clipped at the cut-off; shape (G, S); box_min/box_max (G, 3).
    """

    cluster_verts: np.ndarray
    occlusion: np.ndarray
    points: np.ndarray
    udf: np.ndarray
    shape: np.ndarray
    box_min: np.ndarray
    box_max: np.ndarray
    params: list

    def __len__(self) -> int:
        return len(self.points)

    def save(self, path: Path) -> None:
        from smplicit.formats.fileio import write_artifact

        arrays = {k: getattr(self, k) for k in
                  ("cluster_verts", "occlusion", "points", "udf", "shape", "box_min", "box_max")}
        arrays["params_json"] = np.array(json.dumps(self.params))
        write_artifact(path, "npz", arrays)

    @classmethod
    def load(cls, path: Path) -> GarmentSamples:
        with np.load(path, allow_pickle=False) as d:
            return cls(**{k: d[k] for k in ("cluster_verts", "occlusion", "points", "udf",
                                            "shape", "box_min", "box_max")},
                       params=json.loads(str(d["params_json"])))


def unsigned_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact distance (N,) from points (N, 3) to a triangle mesh, metres (open3d)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                        o3d.core.Tensor(faces.astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int,
                   rng: np.random.Generator) -> np.ndarray:
    """n points (n, 3) uniform by area on a triangle mesh."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    face = rng.choice(len(faces), n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def udf_samples(vertices: np.ndarray, faces: np.ndarray, box: tuple[np.ndarray, np.ndarray],
                cfg: SamplingConfig, rng: np.random.Generator, *,
                body_points: np.ndarray | None = None, probe_points: np.ndarray | None = None,
                opening: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) float32 and their clipped UDF (M,) float32 in network units around one
    garment.

    vertices (V, 3), faces (F, 3): the garment, canonical frame, metres. box: (box_min (3,),
    box_max (3,)) metres, where the uniform share is drawn (the cluster's box).
    body_points (P, 3): the body vertices of the cluster's region (``body_region_points``),
    needed when ``cfg.body_fraction > 0``. probe_points (Q, 3): points on the surfaces of
    other garments of the cluster (``probe_surface_points``), needed when
    ``cfg.probe_fraction > 0``. opening (R, 3): points where the garment's opening removed
    surface (``opening_points``), used when ``cfg.opening_fraction > 0``; None for a garment
    without one. With all three fractions 0 the draws (and so the samples for a given rng)
    are exactly those of the original recipe."""
    m = cfg.points_per_garment
    n_uni = int(m * cfg.uniform_fraction)
    n_open = int(m * cfg.opening_fraction) if opening is not None and len(opening) else 0
    n_fine = int(m * cfg.fine_fraction) - n_open
    if n_fine < 0:
        raise ValueError(f"SamplingConfig.opening_fraction exceeds fine_fraction: {cfg}")
    n_body = int(m * cfg.body_fraction)
    n_probe = int(m * cfg.probe_fraction)
    n_coarse = m - n_uni - n_fine - n_open - n_body - n_probe
    if n_coarse < 0:
        raise ValueError(f"SamplingConfig fractions exceed 1: {cfg}")
    if n_body and body_points is None:
        raise ValueError("SamplingConfig.body_fraction > 0 needs body_points (the body "
                         "vertices of the cluster's region, body_region_points)")
    if n_probe and (probe_points is None or len(probe_points) == 0):
        raise ValueError("SamplingConfig.probe_fraction > 0 needs probe_points (points on "
                         "other garments of the cluster, probe_surface_points)")
    surface = sample_surface(vertices, faces, n_fine + n_coarse, rng)
    sigma = np.r_[np.full(n_fine, cfg.fine_sigma), np.full(n_coarse, cfg.coarse_sigma)]
    parts = [rng.uniform(box[0], box[1], (n_uni, 3)),
             surface + rng.normal(size=surface.shape) * sigma[:, None]]
    if n_body:
        body_points = np.asarray(body_points)
        anchor = body_points[rng.integers(len(body_points), size=n_body)]
        parts.append(anchor + rng.normal(size=(n_body, 3)) * cfg.body_sigma)
    if n_probe:
        probe_points = np.asarray(probe_points)
        anchor = probe_points[rng.integers(len(probe_points), size=n_probe)]
        parts.append(anchor + rng.normal(size=(n_probe, 3)) * cfg.probe_sigma)
    if n_open:
        anchor = np.asarray(opening)[rng.integers(len(opening), size=n_open)]
        parts.append(anchor + rng.normal(size=(n_open, 3)) * cfg.probe_sigma)
    pts = np.concatenate(parts).astype(np.float32)
    d = unsigned_distance(pts, vertices, faces) * UDF_UNITS_PER_METRE
    return pts, np.minimum(d, UDF_CUTOFF).astype(np.float32)


def body_geometry(body: BodyModel, spec: ClusterSpec, shape: torch.Tensor):
    """Cluster vertices (K, 3) and box of one body in the cluster's canonical pose."""
    with torch.no_grad():
        verts = body.canonical(shape, spec.canonical_pose).vertices[0]
    lo, hi = cluster_box(spec, verts, body.region_mask(spec.box_region))
    idx = body.vertex_clusters(spec.encode_region, spec.num_clusters)
    return verts[idx].numpy(), lo.numpy(), hi.numpy()


def body_region_points(body: BodyModel, spec: ClusterSpec, shape: torch.Tensor) -> np.ndarray:
    """(P, 3) body vertices of the cluster's region (``spec.encode_region``) in its canonical
    pose, for ``SamplingConfig.body_fraction``."""
    with torch.no_grad():
        verts = body.canonical(shape, spec.canonical_pose).vertices[0]
    return verts[body.region_mask(spec.encode_region)].numpy()


PROBE_POOL = 4096
"""Points drawn on a garment's probe surfaces; its probe share of the UDF samples picks
from them (``udf_samples``)."""


def probe_surface_points(meshes, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points uniform by area on the union of ``meshes`` ((vertices, faces) pairs):
    the probe surfaces of ``SamplingConfig.probe_fraction``."""
    verts, faces, offset = [], [], 0
    for v, f in meshes:
        verts.append(np.asarray(v, np.float64))
        faces.append(np.asarray(f) + offset)
        offset += len(v)
    return sample_surface(np.concatenate(verts), np.concatenate(faces), n, rng)


def opening_points(body: BodyModel, shape: torch.Tensor, spec: ClusterSpec, garment,
                   rng: np.random.Generator, n: int = PROBE_POOL,
                   min_distance: float = 0.008) -> np.ndarray | None:
    """(R, 3) points on the closed twin of a garment with an opening, where the twin lies over
    ``min_distance`` metres from the garment's learned surface (``garment_vertices``): the
    surface its opening removed. None for a garment without an opening (only open jackets
    have one: ``UpperParams.open_front``). shape (1, S); canonical frame, metres."""
    from smplicit.synth.garments import make_garment

    params = garment.params
    if not getattr(params, "open_front", False):
        return None
    twin = make_garment(body, shape, spec.name, replace(params, open_front=False))
    tv, tf = garment_vertices(twin, spec)
    pts = sample_surface(tv, tf, n, rng)
    far = unsigned_distance(pts, *garment_vertices(garment, spec)) > min_distance
    return pts[far] if far.any() else None


def garment_vertices(garment, spec: ClusterSpec):
    """The surface a cluster model learns: shoes learn the left shoe only (mirrored later)."""
    if spec.name == "shoes":
        return garment.part_mesh("left")
    return garment.vertices, garment.faces


def make_training_set(body: BodyModel, spec: ClusterSpec, n_garments: int, seed: int,
                      cfg: SamplingConfig = SamplingConfig(), garments_per_shape: int = 4,
                      log_every: int = 50) -> GarmentSamples:
    """Sample ``n_garments`` procedural garments of a cluster on random bodies."""
    from smplicit.synth.garments import sample_garment

    rng = np.random.default_rng(seed)
    imager = OcclusionImager(body, spec)
    out = {k: [] for k in ("cluster_verts", "occlusion", "points", "udf", "shape",
                           "box_min", "box_max")}
    params = []
    t0 = time.perf_counter()
    failures = []
    group: list = []  # the garments of the current body: (garment, v, f)

    def new_body():
        shape = random_shape(rng)
        return (shape, *body_geometry(body, spec, shape))

    def flush_group(shape, cverts, lo, hi):
        # Sampled once the body's group is complete: each garment's probes are the others.
        region = body_region_points(body, spec, shape) if cfg.body_fraction > 0 else None
        for j, (g, v, f) in enumerate(group):
            probes = None
            if cfg.probe_fraction > 0:
                others = [(ov, of) for k, (_, ov, of) in enumerate(group) if k != j]
                probes = probe_surface_points(others or [(v, f)], PROBE_POOL, rng)
            opening = (opening_points(body, shape, spec, g, rng)
                       if cfg.opening_fraction > 0 else None)
            pts, d = udf_samples(v, f, (lo, hi), cfg, rng, body_points=region,
                                 probe_points=probes, opening=opening)
            for k, val in (("cluster_verts", cverts),
                           ("occlusion", imager(g.covered_body_vertices)),
                           ("points", pts), ("udf", d), ("shape", shape[0].numpy()),
                           ("box_min", lo), ("box_max", hi)):
                out[k].append(np.asarray(val, dtype=np.float32))
            params.append({"kind": g.kind, **_plain(asdict(g.params))})
        group.clear()

    current = None  # (shape, cluster verts, box min, box max) of the current body
    for i in range(n_garments):
        if i % garments_per_shape == 0:
            if group:
                flush_group(*current)
            current = new_body()
        while True:
            try:
                g = sample_garment(body, current[0], spec.name, rng)
                break
            except ValueError as exc:  # a generator corner case: new body, keep going
                shape = current[0][0].tolist()
                failures.append((shape, str(exc)))
                print(f"  {spec.name}: garment failed on shape {shape}: {exc}")
                if group:  # the garments already made keep their own body
                    flush_group(*current)
                current = new_body()
        group.append((g, *garment_vertices(g, spec)))
        if cfg.probe_fraction == 0:  # no probes: sample at once, the original rng stream
            flush_group(*current)
        if log_every and (i + 1) % log_every == 0:
            print(f"  {spec.name}: {i + 1}/{n_garments} garments "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    if group:
        flush_group(*current)
    return GarmentSamples(**{k: np.stack(v) for k, v in out.items()}, params=params)


def _plain(d: dict) -> dict:
    return {k: (float(v) if isinstance(v, (int, float, np.floating)) and not isinstance(v, bool)
                else v) for k, v in d.items()}


def samples_from_meshes(body: BodyModel, spec: ClusterSpec, meshes, seed: int = 0,
                        cfg: SamplingConfig = SamplingConfig(),
                        probe_garments: int = 3) -> GarmentSamples:
    """Training samples of user garments: ``meshes`` is a list of
    (vertices (V,3), faces (F,3), shape (S,), covered_body_vertices or None), each mesh in
    the cluster's canonical pose on the body of that shape. Without covered vertices, U is
    computed from the body vertices within 3 cm of the garment. With
    ``cfg.probe_fraction > 0`` each garment's probes are up to ``probe_garments`` other
    garments of the list (all lie in the same canonical frame; a single garment probes
    itself)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    imager = OcclusionImager(body, spec)
    out = {k: [] for k in ("cluster_verts", "occlusion", "points", "udf", "shape",
                           "box_min", "box_max")}
    for i, (v, f, shape, covered) in enumerate(meshes):
        shape_t = torch.as_tensor(np.asarray(shape, dtype=np.float32))[None]
        cverts, lo, hi = body_geometry(body, spec, shape_t)
        if covered is None:
            with torch.no_grad():
                bv = body.canonical(shape_t, spec.canonical_pose).vertices[0].numpy()
            d, _ = cKDTree(np.asarray(v)).query(bv, k=1)
            covered = np.flatnonzero(d < 0.03)
        region = body_region_points(body, spec, shape_t) if cfg.body_fraction > 0 else None
        probes = None
        if cfg.probe_fraction > 0:
            others = [j for j in range(len(meshes)) if j != i]
            pick = rng.permutation(others)[:probe_garments] if others else [i]
            probes = probe_surface_points([(meshes[j][0], meshes[j][1]) for j in pick],
                                          PROBE_POOL, rng)
        box = (np.minimum(lo, v.min(0)), np.maximum(hi, v.max(0)))
        pts, d = udf_samples(np.asarray(v, np.float32), np.asarray(f), box, cfg, rng,
                             body_points=region, probe_points=probes)
        for k, val in (("cluster_verts", cverts), ("occlusion", imager(covered)), ("points", pts),
                       ("udf", d), ("shape", shape_t[0].numpy()), ("box_min", lo),
                       ("box_max", hi)):
            out[k].append(np.asarray(val, dtype=np.float32))
    return GarmentSamples(**{k: np.stack(v) for k, v in out.items()},
                          params=[{"kind": "user"}] * len(meshes))


def load_garment_folder(folder: str | Path):
    """Read a folder of user garments for training.

    Format: ``folder/NAME.obj`` (a garment mesh in the cluster's canonical pose, metres,
    canonical frame) and ``folder/NAME.json`` with ``{"shape": [...]}`` (the body shape it was
    made on) and optionally ``"covered_body_vertices": [...]``. Returns the list that
    :func:`samples_from_meshes` takes.
    """
    import trimesh

    folder = Path(folder)
    meshes = []
    for obj in sorted(folder.glob("*.obj")):
        meta_path = obj.with_suffix(".json")
        if not meta_path.exists():
            raise FileNotFoundError(f"{obj}: needs {meta_path.name} with the body shape")
        meta = json.loads(meta_path.read_text())
        if "shape" not in meta:
            raise ValueError(f"{meta_path}: missing 'shape'")
        mesh = trimesh.load(obj, process=False, force="mesh")
        covered = meta.get("covered_body_vertices")
        meshes.append((np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces),
                       np.asarray(meta["shape"], np.float32),
                       None if covered is None else np.asarray(covered, np.int64)))
    if not meshes:
        raise FileNotFoundError(f"{folder}: no .obj garments found")
    return meshes
