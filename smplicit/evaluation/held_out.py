"""Held-out procedural garments of a cluster, sampled like its training set, and the
trainable form of loaded weights that fits their codes."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from smplicit.body import BodyModel, random_shape
from smplicit.core.clusters import ClusterSpec
from smplicit.core.model import ClusterWeights
from smplicit.evaluation.json_io import json_safe
from smplicit.training.cluster import ClusterModel
from smplicit.training.data import (
    PROBE_POOL,
    SamplingConfig,
    body_geometry,
    body_region_points,
    garment_vertices,
    probe_surface_points,
    udf_samples,
)

__all__ = ["HeldOutGarment", "cluster_model", "held_out_garments"]


@dataclass(frozen=True, eq=False)
class HeldOutGarment:
    """One held-out procedural garment on its body, with what fitting needs.

    shape (1, S); vertices (V, 3) float32 / faces (F, 3) int64: the surface the cluster
    learns (the left shoe for shoes), canonical pose, metres; cluster_verts (K, 3);
    points (M, 3) canonical metres; udf (M,) network units clipped at the cut-off;
    occlusion (2, R, R).
    """

    seed: int
    kind: str
    params: dict
    shape: torch.Tensor
    vertices: np.ndarray
    faces: np.ndarray
    cluster_verts: np.ndarray
    points: np.ndarray
    udf: np.ndarray
    occlusion: np.ndarray



def held_out_garments(body: BodyModel, spec: ClusterSpec, n: int, seed: int,
                      sampling: SamplingConfig | None = None,
                      max_tries: int = 10, probe_garments: int = 3) -> list[HeldOutGarment]:
    """n procedural garments of a cluster, garment i from ``default_rng(seed + i)``, sampled
    like the training set (``SamplingConfig()`` by default). With
    ``sampling.probe_fraction > 0`` the probe surfaces are ``probe_garments`` more garments
    of the cluster on the same body, drawn from a stream of their own (so the garment is the
    one of a probe-free run)."""
    from smplicit.core.cut_encoder import OcclusionImager
    from smplicit.synth.garments import sample_garment

    imager = OcclusionImager(body, spec)
    sampling = sampling or SamplingConfig()
    out = []
    for i in range(n):
        rng = np.random.default_rng(seed + i)
        for _ in range(max_tries):  # a generator corner case: a new body, like training
            shape = random_shape(rng)
            try:
                garment = sample_garment(body, shape, spec.name, rng)
                break
            except ValueError:
                continue
        else:
            raise RuntimeError(f"{spec.name}: no garment built for seed {seed + i}")
        cverts, lo, hi = body_geometry(body, spec, shape)
        v, f = garment_vertices(garment, spec)
        body_pts = (body_region_points(body, spec, shape) if sampling.body_fraction > 0
                    else None)
        probes = None
        if sampling.probe_fraction > 0:
            probe_rng = np.random.default_rng([seed + i, 1])
            others = []
            for _ in range(probe_garments * max_tries):  # corner cases: draw another
                if len(others) == probe_garments:
                    break
                try:
                    others.append(garment_vertices(sample_garment(body, shape, spec.name,
                                                                  probe_rng), spec))
                except ValueError:
                    continue
            probes = probe_surface_points(others or [(v, f)], PROBE_POOL, probe_rng)
        pts, d = udf_samples(v, f, (lo, hi), sampling, rng, body_points=body_pts,
                             probe_points=probes)
        out.append(HeldOutGarment(seed + i, garment.kind, json_safe(asdict(garment.params)),
                                  shape, v, f, cverts, pts, d,
                                  imager(garment.covered_body_vertices)))
    return out


def cluster_model(weights: ClusterWeights) -> ClusterModel:
    """The trainable form (decoder + cut encoder) of loaded weights, for ``fit_codes``."""
    model = ClusterModel(weights.cluster)
    model.decoder.load_state_dict(weights.decoder.state_dict())
    if model.cut_encoder is not None:
        if weights.cut_encoder is None:
            model.cut_encoder = None  # z_cut then starts from the latent mean
        else:
            model.cut_encoder.load_state_dict(weights.cut_encoder.state_dict())
    return model.eval()
