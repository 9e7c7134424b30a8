"""(b) Validity: random codes from the latent Gaussian must mesh to one main surface."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from smplicit.core.model import SMPLicit
from smplicit.evaluation.config import EvalConfig
from smplicit.evaluation.mesh_checks import (
    delivered_mesh,
    largest_component_fraction,
    mesh_raw,
    shell_fraction,
)

__all__ = ["ValidityResult", "evaluate_validity"]


@dataclass
class ValidityResult:
    """Random codes from the latent Gaussian, meshed on the average body."""

    n: int
    valid_fraction: float
    """Fraction of codes giving a non-empty raw mesh whose largest component holds enough
    faces (strict: every floater counts)."""
    valid_fraction_delivered: float
    """The same on the mesh ``mesh_canonical`` delivers (``delivered_mesh``: components
    under 5 % of the largest dropped, then the second sheet of a closed shell)."""
    valid_fraction_shell: float
    """The same on the raw mesh, counting the nested sheets of one closed shell as one
    surface (``shell_fraction``, gap ``SMPLicit.sheet_gap``)."""
    empty: int
    largest_component: list[float]
    """Per code: fraction of the raw mesh's faces in its largest component (0 when empty)."""
    largest_component_delivered: list[float]
    shell_component: list[float]
    components: list[int]
    mesh_seconds_mean: float


def evaluate_validity(model: SMPLicit, cfg: EvalConfig) -> ValidityResult:
    shape = model.body.default_shape(1)
    gen = torch.Generator().manual_seed(cfg.seed)
    gap = model.sheet_gap(cfg.cluster, shape, cfg.sample_resolution)
    fractions, delivered, shells, comps, empty, seconds = [], [], [], [], 0, []
    for _ in range(cfg.n_samples):
        code = model.sample(cfg.cluster, generator=gen)
        t0 = time.perf_counter()
        v, f = mesh_raw(model, code, shape, cfg.sample_resolution)
        seconds.append(time.perf_counter() - t0)
        n_comp, frac = largest_component_fraction(f, len(v))
        v2, f2 = delivered_mesh(model, cfg.cluster, shape, cfg.sample_resolution, v, f)
        empty += len(f) == 0
        fractions.append(frac)
        delivered.append(largest_component_fraction(f2, len(v2))[1])
        shells.append(shell_fraction(v, f, gap))
        comps.append(n_comp)
    share = lambda fr: float(np.mean([x >= cfg.valid_fraction for x in fr])) if fr else math.nan
    return ValidityResult(cfg.n_samples, share(fractions), share(delivered), share(shells),
                          empty, fractions, delivered, shells, comps,
                          float(np.mean(seconds)) if seconds else math.nan)
