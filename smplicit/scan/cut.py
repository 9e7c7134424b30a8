"""A start for a garment's cut read off its scan: which body vertices it covers.

The cut encoder (``cut_encoder.CutEncoder``) maps the body-occlusion image U (which of the
region's body vertices a garment covers, seen front and back) to z_cut. A scan tells that
directly: in the cluster's canonical pose, a body vertex is covered when the ray along its
outward normal meets the garment's pulled-back scan points (within ``hit_radius`` of the
ray, before ``reach``), as the procedural garments' coverage is defined (rays from the skin,
``synth.garment_hanging.covered_by``). The scoring of the starts is an L1 on distances
clipped at 1 cm, which does not see how far a short skirt's hem is from a long skirt's:
this start carries the length in.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial import cKDTree

from smplicit.core.cut_encoder import OcclusionImager
from smplicit.core.model import GarmentCode, SMPLicit
from smplicit.geometry.layers import vertex_normals


@dataclass(frozen=True)
class CoverageConfig:
    """How a garment's coverage of the body is read off its scan points."""

    reach: dict[str, float] = field(default_factory=lambda: {
        "upper": 0.15, "pants": 0.12, "skirt": 0.5, "hair": 0.15, "shoes": 0.06})
    """Cluster -> metres along a vertex's normal within which the garment covers it."""
    step: float = 0.01
    """Metres between two probes along a ray."""
    hit_radius: float = 0.015
    """Metres: a probe this close to a garment point hits the garment."""


_IMAGERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _imager(model: SMPLicit, cluster: str) -> OcclusionImager:
    cache = _IMAGERS.setdefault(model.body, {})
    if cluster not in cache:
        cache[cluster] = OcclusionImager(model.body, model.spec(cluster))
    return cache[cluster]


def covered_vertices(model: SMPLicit, cluster: str, shape: torch.Tensor,
                     canonical_points: np.ndarray, cfg: CoverageConfig) -> np.ndarray:
    """(K,) int64 body vertices of the cluster's region that the garment's canonical scan
    points (G, 3) cover, on the body of ``shape`` (1, S) in the cluster's canonical pose."""
    imager = _imager(model, cluster)
    with torch.no_grad():
        canon = model.body.canonical(shape, model.spec(cluster).canonical_pose)
    verts = canon.vertices[0].numpy().astype(np.float64)
    normals = vertex_normals(verts, model.body.faces.numpy())
    region = imager.region
    reach = cfg.reach.get(cluster, 0.15)
    t = np.arange(cfg.step, reach + 1e-9, cfg.step)  # (T,)
    probes = verts[region, None] + normals[region, None] * t[None, :, None]  # (R, T, 3)
    d, _ = cKDTree(canonical_points).query(probes.reshape(-1, 3),
                                           distance_upper_bound=cfg.hit_radius, workers=1)
    hit = np.isfinite(d).reshape(len(region), len(t)).any(1)
    return region[hit].astype(np.int64)


def cut_start(model: SMPLicit, cluster: str, shape: torch.Tensor,
              canonical_points: np.ndarray, cfg: CoverageConfig) -> GarmentCode | None:
    """The cut encoder's code for the coverage of canonical scan points (G, 3), with the
    latent mean's z_style; None for a cluster without a cut encoder (shoes, official)."""
    weights = model.cluster(cluster)
    if weights.cut_encoder is None or len(canonical_points) == 0:
        return None
    u = _imager(model, cluster)(covered_vertices(model, cluster, shape, canonical_points, cfg))
    with torch.no_grad():
        z_cut = weights.cut_encoder(torch.from_numpy(u)[None])[0]
    return GarmentCode(cluster, z_cut, model.mean_code(cluster).z_style.clone(), "coverage")
