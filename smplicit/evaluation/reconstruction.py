"""(a) Reconstruction: held-out garments fitted by z alone, meshed and compared with the true
meshes."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from smplicit.core.clusters import get_spec
from smplicit.core.model import ClusterWeights, GarmentCode, SMPLicit
from smplicit.core.network import UDF_CUTOFF, UDF_UNITS_PER_METRE
from smplicit.evaluation.config import EvalConfig
from smplicit.evaluation.held_out import HeldOutGarment, cluster_model
from smplicit.evaluation.mesh_checks import Coverage, coverage
from smplicit.evaluation.metrics import chamfer_mm
from smplicit.geometry.surfaces import point_to_surface_mm
from smplicit.training.cluster import CodeFitConfig, CodeStart, SurfaceQuery, fit_codes

__all__ = ["ReconstructionScore", "evaluate_reconstruction", "surface_query"]


@dataclass
class ReconstructionScore:
    """One held-out garment fitted by z alone and meshed at one resolution (mm)."""

    seed: int
    kind: str
    resolution: int
    chamfer_mm: float
    """Mean bidirectional surface distance, 0.5 * (pred_to_true + true_to_pred)."""
    pred_to_true_mm: float
    """Mean distance from the reconstructed surface to the true one (accuracy)."""
    true_to_pred_mm: float
    """Mean distance from the true surface to the reconstruction (completeness)."""
    udf_l1_mm: float
    """Mean |C - D| of the fitted field over the garment's UDF samples, mm."""
    faces: int
    mesh_seconds: float
    cover_true: Coverage
    """Coverage of the body by the true garment."""
    cover_pred: Coverage
    """Coverage of the body by the reconstruction."""


def surface_query(model: SMPLicit, cluster: str,
                  garments: list[HeldOutGarment]) -> SurfaceQuery:
    """The held-out garments' exact distance fields, asked in their cluster boxes."""
    boxes = [model.box(cluster, g.shape) for g in garments]

    def udf(i: int, points: np.ndarray) -> np.ndarray:
        g = garments[i]
        d = point_to_surface_mm(points, g.vertices, g.faces) / 1000 * UDF_UNITS_PER_METRE
        return np.minimum(d, UDF_CUTOFF)

    return SurfaceQuery(torch.stack([b[0] for b in boxes]), torch.stack([b[1] for b in boxes]),
                        udf)


def evaluate_reconstruction(model: SMPLicit, weights: ClusterWeights,
                            garments: list[HeldOutGarment], cfg: EvalConfig,
                            timing: dict) -> list[ReconstructionScore]:
    spec = get_spec(cfg.cluster)
    net = cluster_model(weights)
    G = len(garments)
    stack = lambda name: torch.from_numpy(np.stack([getattr(g, name) for g in garments]))
    cverts, points, udf = stack("cluster_verts"), stack("points"), stack("udf")
    lat = weights.latents
    z_style0 = lat["z_style_mean"].expand(G, -1)
    z_cut0 = lat["z_cut_mean"].expand(G, -1) if "z_cut_mean" in lat else None
    occlusion = stack("occlusion") if net.cut_encoder is not None else None
    query = surface_query(model, cfg.cluster, garments) if cfg.query_surface else None
    t0 = time.perf_counter()
    z_cut, z_style = fit_codes(net, cverts, points, udf,
                               start=CodeStart(occlusion, z_cut0, z_style0),
                               cfg=CodeFitConfig(steps=cfg.fit_steps), query=query)
    timing["fit_seconds"] = time.perf_counter() - t0
    timing["fit_seconds_per_garment"] = timing["fit_seconds"] / max(G, 1)
    scores = []
    for i, g in enumerate(garments):
        zc = None if z_cut is None else z_cut[i]
        with torch.no_grad():
            pred = net.udf(cverts[i : i + 1], None if zc is None else zc[None],
                           z_style[i : i + 1], points[i : i + 1])
        l1_mm = float((pred - udf[i : i + 1]).abs().mean()) / UDF_UNITS_PER_METRE * 1000
        code = GarmentCode(cfg.cluster, zc, z_style[i], f"heldout-{g.seed}")
        true_cov = coverage(model.body, spec, g.shape, g.vertices, g.faces, cfg.cover_radius)
        for res in cfg.resolutions:
            t1 = time.perf_counter()
            mesh = model.mesh_canonical(code, g.shape, resolution=res)
            dt = time.perf_counter() - t1
            if len(mesh.faces):
                ch = chamfer_mm(mesh, (g.vertices, g.faces), n_samples=cfg.chamfer_samples,
                                seed=g.seed)
                ch_vals = (ch.bidirectional_mean, ch.a_to_b_mean, ch.b_to_a_mean)
            else:
                ch_vals = (math.nan,) * 3
            cov = coverage(model.body, spec, g.shape, mesh.vertices, mesh.faces,
                           cfg.cover_radius)
            scores.append(ReconstructionScore(g.seed, g.kind, res, *ch_vals, l1_mm,
                                              len(mesh.faces), dt, true_cov, cov))
    return scores
