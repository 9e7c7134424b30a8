"""(a)-(d) for one garment cluster: held-out data, reconstruction, validity, directions and
the time each took."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from smplicit.core.clusters import get_spec
from smplicit.core.model import ClusterWeights, SMPLicit
from smplicit.evaluation.config import EvalConfig
from smplicit.evaluation.directions import DirectionSweep, evaluate_directions
from smplicit.evaluation.held_out import held_out_garments
from smplicit.evaluation.json_io import json_safe
from smplicit.evaluation.reconstruction import ReconstructionScore, evaluate_reconstruction
from smplicit.evaluation.validity import ValidityResult, evaluate_validity
from smplicit.training.data import SamplingConfig

__all__ = ["ClusterEvaluation", "evaluate_cluster"]


@dataclass
class ClusterEvaluation:
    """Everything measured for one cluster (written to ``eval.json``)."""

    cluster: str
    weights: str
    config: dict
    reconstruction: list[ReconstructionScore]
    reconstruction_summary: dict
    validity: ValidityResult | None
    directions: list[DirectionSweep]
    timing: dict = field(default_factory=dict)


def _summary(scores: list[ReconstructionScore]) -> dict:
    out = {}
    for res in sorted({s.resolution for s in scores}):
        rows = [s for s in scores if s.resolution == res]
        mean = lambda k, rows=rows: float(np.nanmean([getattr(s, k) for s in rows]))
        out[str(res)] = {"n": len(rows), "chamfer_mm": mean("chamfer_mm"),
                         "chamfer_mm_median": float(np.nanmedian([s.chamfer_mm for s in rows])),
                         "chamfer_mm_max": float(np.nanmax([s.chamfer_mm for s in rows])),
                         "pred_to_true_mm": mean("pred_to_true_mm"),
                         "true_to_pred_mm": mean("true_to_pred_mm"),
                         "udf_l1_mm": mean("udf_l1_mm"),
                         "empty": sum(s.faces == 0 for s in rows),
                         "mesh_seconds": mean("mesh_seconds")}
    return out


def evaluate_cluster(cfg: EvalConfig, weights_path: Path | None = None,
                     model: SMPLicit | None = None, log=print) -> ClusterEvaluation:
    """Run (a)-(d) for one cluster; ``weights_path`` defaults to the shipped weights."""
    model = model or SMPLicit()
    weights = (model.cluster(cfg.cluster) if weights_path is None
               else ClusterWeights(Path(weights_path)))  # any file, not only <cluster>.pt
    if weights.cluster != cfg.cluster:
        raise ValueError(f"{weights.path}: holds cluster {weights.cluster!r}, not {cfg.cluster!r}")
    model.use_weights(weights)
    spec = get_spec(cfg.cluster)
    timing: dict = {}
    t_all = time.perf_counter()
    t0 = time.perf_counter()
    # The garments are sampled like the weights' training set (body_fraction included).
    probe = cfg.probe_fraction
    if probe is None:
        probe = weights.train_config.get("probe_fraction", 0.0)
    sampling = SamplingConfig(body_fraction=weights.train_config.get("body_fraction", 0.0),
                              probe_fraction=probe)
    garments = held_out_garments(model.body, spec, cfg.n_garments, cfg.seed, sampling,
                                 probe_garments=cfg.probe_garments)
    timing["data_seconds"] = time.perf_counter() - t0
    log(f"{cfg.cluster}: {len(garments)} held-out garments ({timing['data_seconds']:.0f} s), "
        f"fitting z ({cfg.fit_steps} steps)")
    t0 = time.perf_counter()
    scores = evaluate_reconstruction(model, weights, garments, cfg, timing)
    timing["reconstruction_seconds"] = time.perf_counter() - t0
    log(f"{cfg.cluster}: reconstruction done ({timing['reconstruction_seconds']:.0f} s)")
    validity = None
    if cfg.n_samples > 0:
        t0 = time.perf_counter()
        validity = evaluate_validity(model, cfg)
        timing["validity_seconds"] = time.perf_counter() - t0
        log(f"{cfg.cluster}: validity done ({timing['validity_seconds']:.0f} s)")
    t0 = time.perf_counter()
    directions = evaluate_directions(model, cfg) if cfg.pca_components > 0 else []
    timing["directions_seconds"] = time.perf_counter() - t0
    timing["total_seconds"] = time.perf_counter() - t_all
    return ClusterEvaluation(cfg.cluster, str(weights.path), json_safe(asdict(cfg)), scores,
                             _summary(scores), validity, directions, timing)
