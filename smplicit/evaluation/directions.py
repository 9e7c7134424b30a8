"""(c) Latent directions: what the mean code moved along each z_cut PCA direction covers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smplicit.core.clusters import get_spec
from smplicit.core.model import SMPLicit
from smplicit.evaluation.config import MAIN_MEASURE, MIN_RANGE, EvalConfig
from smplicit.evaluation.mesh_checks import coverage, delivered_mesh, mesh_raw

__all__ = ["DirectionSweep", "evaluate_directions"]


@dataclass
class DirectionSweep:
    """The mean code moved along one z_cut PCA direction."""

    component: int
    std: float
    """Standard deviation of z_cut along the direction (training set)."""
    steps: list[float]
    arms: list[float]
    legs: list[float]
    min_y: list[float]
    faces: list[int]
    controls: list[str]
    """Measures this direction moves clearly and consistently (|Spearman| >= 0.85, i.e. at
    most one adjacent swap over 5 steps, and a range >= 0.1 for a fraction, >= 5 cm for
    min_y)."""
    main_measure: str = ""
    main_monotone: bool | None = None
    """Whether the cluster's main measure (``MAIN_MEASURE``) is monotone, 1 % / 5 mm slack
    (a flat measure counts as monotone: read it with ``main_range``)."""
    main_range: float | None = None
    """max - min of the main measure over the steps."""
    main_passes: bool | None = None
    """Monotone and moving: a range >= 0.1 (fractions) or >= 5 cm (min y)."""


def _spearman(x: list[float], y: list[float]) -> float:
    from scipy.stats import spearmanr

    y = np.asarray(y, float)
    if not np.all(np.isfinite(y)) or np.ptp(y) == 0:
        return 0.0
    return float(spearmanr(x, y).statistic)


def _monotone(values: list[float], slack: float) -> bool:
    d = np.diff(np.asarray(values, float))
    return bool(np.all(np.isfinite(d)) and (np.all(d >= -slack) or np.all(d <= slack)))


def evaluate_directions(model: SMPLicit, cfg: EvalConfig) -> list[DirectionSweep]:
    lat = model.cluster(cfg.cluster).latents
    if "z_cut_pca" not in lat:
        return []
    spec = get_spec(cfg.cluster)
    shape = model.body.default_shape(1)
    base = model.mean_code(cfg.cluster)
    sweeps = []
    n_comp = min(cfg.pca_components, lat["z_cut_pca"].shape[0])
    for c in range(n_comp):
        rows = {"arms": [], "legs": [], "min_y": [], "faces": []}
        for a in cfg.pca_steps:
            v, f = mesh_raw(model, model.pca_edit(base, c, a), shape, cfg.sample_resolution)
            v, f = delivered_mesh(model, cfg.cluster, shape, cfg.sample_resolution, v, f)
            cov = coverage(model.body, spec, shape, v, f, cfg.cover_radius)
            for k in ("arms", "legs", "min_y"):
                rows[k].append(getattr(cov, k))
            rows["faces"].append(len(f))
        steps = list(cfg.pca_steps)
        spread = {k: float(np.nanmax(rows[k]) - np.nanmin(rows[k])) if np.isfinite(
            rows[k]).any() else 0.0 for k in MIN_RANGE}
        controls = [k for k in MIN_RANGE if abs(_spearman(steps, rows[k])) >= 0.85
                    and spread[k] >= MIN_RANGE[k]]
        sweep = DirectionSweep(c, float(lat["z_cut_pca_var"][c].sqrt()), steps, rows["arms"],
                               rows["legs"], rows["min_y"], rows["faces"], controls)
        main = MAIN_MEASURE.get(cfg.cluster)
        if main:
            sweep.main_measure = main
            sweep.main_monotone = _monotone(rows[main], 0.005 if main == "min_y" else 0.01)
            sweep.main_range = spread[main]
            sweep.main_passes = sweep.main_monotone and spread[main] >= MIN_RANGE[main]
        sweeps.append(sweep)
    return sweeps
