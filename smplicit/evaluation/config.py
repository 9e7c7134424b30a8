"""What a held-out evaluation of one garment cluster measures, and its pass marks."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MAIN_MEASURE", "MIN_HELD_OUT_SEED", "MIN_RANGE", "EvalConfig"]

MIN_HELD_OUT_SEED = 1000
"""Seeds below this could collide with training streams; the CLI refuses them."""
MAIN_MEASURE = {"upper": "arms", "pants": "legs", "skirt": "min_y", "hair": "min_y"}
"""The measure the first z_cut direction is expected to move monotonically, per cluster."""
MIN_RANGE = {"arms": 0.1, "legs": 0.1, "min_y": 0.05}
"""Smallest change over the PCA steps that counts as 'this direction controls it'."""


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation of one garment cluster."""

    cluster: str = "upper"
    """Garment cluster: upper, pants, skirt, hair or shoes."""
    n_garments: int = 8
    """Held-out garments reconstructed in (a)."""
    seed: int = 1000
    """Garment i uses ``default_rng(seed + i)`` for its body shape and its parameters."""
    fit_steps: int = 300
    """Adam steps of ``fit_codes`` on z."""
    query_surface: bool = True
    """Scan fitting: the fit also asks the true garment's distance where it puts surface
    (``train.SurfaceQuery``); False fits the fixed UDF samples only."""
    resolutions: tuple[int, ...] = (128,)
    """Grid resolutions at which each fit is meshed in (a)."""
    n_samples: int = 40
    """Random codes meshed in (b)."""
    sample_resolution: int = 128
    """Grid resolution of (b) and (c)."""
    valid_fraction: float = 0.9
    """(b): the largest component must hold at least this fraction of the faces."""
    pca_steps: tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    """(c): positions along each PCA direction, in standard deviations."""
    pca_components: int = 2
    """(c): how many z_cut PCA directions are swept."""
    cover_radius: float = 0.03
    """(c): a body vertex is covered when the garment mesh is within this distance, metres."""
    chamfer_samples: int = 50_000
    """Surface samples per mesh for ``chamfer_mm``."""
    probe_fraction: float | None = None
    """Share of each held-out garment's UDF samples around other garments of the cluster on
    its body (``SamplingConfig.probe_fraction``); None: as the weights were trained."""
    probe_garments: int = 3
    """Other garments drawn on each held-out body as probe surfaces."""
