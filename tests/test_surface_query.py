"""Scan fitting with surface queries: fixed UDF samples miss a spurious hem, queries see it."""

from __future__ import annotations

import pytest
import torch

from smplicit.core.clusters import get_spec
from smplicit.core.model import WEIGHTS_DIR, GarmentCode, SMPLicit
from smplicit.evaluation.held_out import cluster_model, held_out_garments
from smplicit.evaluation.reconstruction import surface_query
from smplicit.training.cluster import CodeFitConfig, CodeStart, fit_codes
from smplicit.training.data import SamplingConfig

pytestmark = pytest.mark.skipif(not (WEIGHTS_DIR / "skirt.pt").exists(),
                                reason="needs the shipped skirt weights")


@pytest.mark.slow
def test_surface_queries_pull_a_spurious_hem_up_to_the_true_one(anny_body):
    model = SMPLicit(anny_body)
    weights = model.cluster("skirt")
    sampling = SamplingConfig(body_fraction=0.15, probe_fraction=0.15)  # as trained
    # Held-out seed 1001, a midi skirt: fitted to its fixed samples the hem hangs low
    # (measured: 20 cm at these 150 steps and 64^3, 12 cm at 300 steps and 128^3; queried
    # 1.5 cm and 0 cm).
    (g,) = held_out_garments(anny_body, get_spec("skirt"), 1, 1001, sampling)
    net = cluster_model(weights)
    t = lambda name: torch.from_numpy(getattr(g, name)[None])
    args = (net, t("cluster_verts"), t("points"), t("udf"))
    kw = {"start": CodeStart(occlusion=t("occlusion"),
                             z_style=weights.latents["z_style_mean"][None]),
          "cfg": CodeFitConfig(steps=150)}
    true_low = float(g.vertices[:, 1].min())
    lows = {}
    for name, query in (("fixed", None), ("queried", surface_query(model, "skirt", [g]))):
        z_cut, z_style = fit_codes(*args, query=query, **kw)
        mesh = model.mesh_canonical(GarmentCode("skirt", z_cut[0], z_style[0]), g.shape, 64)
        lows[name] = float(mesh.vertices[:, 1].min()) - true_low
    assert lows["fixed"] < -0.06  # the spurious hem: more than 6 cm too low
    assert abs(lows["queried"]) < 0.03, lows
