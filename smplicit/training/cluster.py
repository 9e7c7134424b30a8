"""Train one SMPLicit garment cluster on procedural (or user) garments.

Model: the official decoder C(P_beta(p), z_cut, z_style) (``smplicit.core.network``), a cut encoder
f(U) -> z_cut (``smplicit.core.cut_encoder``) and one z_style per training garment learnt as an
auto-decoder (DeepSDF). Loss: |C - D| on distances clipped at the 10 mm cut-off, plus
``lambda_z`` |z|^2; Gaussian noise on z during training. Adam with cosine decay, checkpoints
and resume, fixed seeds. After training: latent mean/std, the PCA directions of z_cut, and the
named prototypes as z vectors, all saved with the weights.

The command is ``smplicit.cli.train``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from smplicit.body import build_body_model
from smplicit.core.clusters import get_spec
from smplicit.core.cut_encoder import CutEncoder, OcclusionImager
from smplicit.core.network import GarmentDecoder
from smplicit.core.udf_eval import FoldedDecoder, zero_subnormals_
from smplicit.training.data import (
    PROBE_POOL,
    GarmentSamples,
    SamplingConfig,
    body_geometry,
    body_region_points,
    garment_vertices,
    probe_surface_points,
    udf_samples,
)


@dataclass(frozen=True)
class TrainConfig:
    """Training of one garment cluster."""

    cluster: str = "upper"
    """Garment cluster: upper, pants, skirt, hair or shoes."""
    n_garments: int = 320
    """Procedural training garments."""
    body_fraction: float = 0.15
    """Fraction of training points drawn around the body surface, where a garment may be
    absent (``SamplingConfig.body_fraction``). Without them the decoder puts surface on every
    arm whatever the code (measured: upper held-out Chamfer 40.9 mm at 0, 8.2 mm at 0.25).
    The shipped hair, skirt and upper weights use 0.15 (with probes), pants and shoes 0.25
    without probes (scripts/train_all.sh gives each cluster's recipe)."""
    probe_fraction: float = 0.15
    """Fraction of training points around the other garments of the same body
    (``SamplingConfig.probe_fraction``): where a garment of the cluster could have surface
    but this one has none (a short cut under long hair, a hem above a longer one). Measured
    on hair, 700 steps: held-out Chamfer 35.2 mm without, 5.96 mm with 0.15."""
    opening_fraction: float = 0.0
    """Fraction of an open jacket's training points around the surface its opening removed
    (``SamplingConfig.opening_fraction``)."""
    steps: int = 700
    """Optimisation steps."""
    batch_garments: int = 12
    """Garments per step."""
    points_per_garment: int = 1536
    """Points per garment per step."""
    lr_net: float = 1e-3
    """Adam learning rate of the decoder and the cut encoder."""
    lr_codes: float = 1e-2
    """Adam learning rate of the style codes."""
    final_lr_fraction: float = 0.05
    """Cosine decay of every learning rate down to this fraction."""
    lambda_z: float = 1e-4
    """Weight of the squared norm of the codes."""
    z_noise: float = 1e-2
    """Std of the Gaussian noise added to z during training."""
    seed: int = 0
    """Seed of data, initialisation and batches."""
    checkpoint_every: int = 250
    """Steps between checkpoints."""


def folded_udf(folded: FoldedDecoder, points: torch.Tensor) -> torch.Tensor:
    """Batched, differentiable folded evaluation: points (B, N, 3) -> (B, N) network units.

    One matmul per layer over all B*N points (per-element biases broadcast), which is what
    training wants; ``FoldedDecoder.udf`` loops over B and chunks N to bound memory instead.
    """
    B, N, _ = points.shape
    h = points
    for w_t, bias in zip(folded.weights_t, folded.biases):
        h = (h.reshape(B * N, -1) @ w_t).reshape(B, N, -1) + bias[:, None, :]
        h = torch.relu(h)
    return h @ folded.out_weight + folded.out_bias


class ClusterModel(nn.Module):
    """Decoder + cut encoder of one cluster (the unit that is trained and shipped)."""

    def __init__(self, cluster: str):
        super().__init__()
        self.spec = get_spec(cluster)
        self.decoder = GarmentDecoder(self.spec.decoder)
        n_cut = self.spec.decoder.n_z_cut
        self.cut_encoder = CutEncoder(n_cut) if n_cut > 0 else None

    def z_cut(self, occlusion: torch.Tensor) -> torch.Tensor | None:
        return None if self.cut_encoder is None else self.cut_encoder(occlusion)

    def udf(self, cluster_verts, z_cut, z_style, points) -> torch.Tensor:
        """(B, N) network units for points (B, N, 3); differentiable in everything."""
        return folded_udf(FoldedDecoder.from_network(self.decoder, cluster_verts, z_cut, z_style),
                          points)


def _lr_factor(step: int, cfg: TrainConfig) -> float:
    t = min(step / max(cfg.steps, 1), 1.0)
    return cfg.final_lr_fraction + (1 - cfg.final_lr_fraction) * 0.5 * (1 + math.cos(math.pi * t))


def train(cfg: TrainConfig, data: GarmentSamples, out_dir: Path, resume: bool = False,
          log_every: int = 50) -> dict:
    """Train; returns the final metrics. Checkpoints go to ``out_dir/checkpoint.pt``."""
    from tqdm import tqdm

    torch.manual_seed(cfg.seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = ClusterModel(cfg.cluster)
    n_style = model.spec.decoder.n_z_style
    codes = nn.Embedding(len(data), n_style)
    nn.init.normal_(codes.weight, 0.0, 0.01)
    groups = [{"params": model.parameters(), "lr": cfg.lr_net},
              {"params": codes.parameters(), "lr": cfg.lr_codes}]
    opt = torch.optim.Adam(groups)
    start, history = 0, []
    ckpt = out_dir / "checkpoint.pt"
    if resume and ckpt.exists():
        state = torch.load(ckpt, weights_only=True)
        model.load_state_dict(state["model"])
        codes.load_state_dict(state["codes"])
        opt.load_state_dict(state["opt"])
        start, history = int(state["step"]), json.loads(state["history"])
    tensors = {k: torch.from_numpy(getattr(data, k)) for k in
               ("cluster_verts", "occlusion", "points", "udf")}
    G, M = data.points.shape[:2]
    gen = torch.Generator().manual_seed(cfg.seed + start)
    t0 = time.perf_counter()
    bar = tqdm(range(start, cfg.steps), initial=start, total=cfg.steps, desc=cfg.cluster,
               mininterval=5.0)
    for step in bar:
        for group, base in zip(opt.param_groups, (cfg.lr_net, cfg.lr_codes)):
            group["lr"] = base * _lr_factor(step, cfg)
        g = torch.randint(G, (cfg.batch_garments,), generator=gen)
        p = torch.randint(M, (cfg.batch_garments, cfg.points_per_garment), generator=gen)
        pts = torch.gather(tensors["points"][g], 1, p[..., None].expand(-1, -1, 3))
        target = torch.gather(tensors["udf"][g], 1, p)
        z_style = codes(g)
        z_cut = model.z_cut(tensors["occlusion"][g])
        reg = (z_style**2).sum(1).mean()
        noisy_style = z_style + cfg.z_noise * torch.randn_like(z_style)
        if z_cut is not None:
            reg = reg + (z_cut**2).sum(1).mean()
            z_cut = z_cut + cfg.z_noise * torch.randn_like(z_cut)
        pred = model.udf(tensors["cluster_verts"][g], z_cut, noisy_style, pts)
        l1 = (pred - target).abs().mean()
        loss = l1 + cfg.lambda_z * reg
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        zero_subnormals_(model.parameters())
        if (step + 1) % log_every == 0 or step + 1 == cfg.steps:
            # Mean |C| on points within 1 mm of the surface: "how sharp is the surface".
            near = target < 0.01
            sharp = float(pred.detach()[near].abs().mean() * 100) if near.any() else float("nan")
            history.append({"step": step + 1, "l1_mm": l1.item() * 100, "surface_mm": sharp,
                            "seconds": time.perf_counter() - t0})
            bar.set_postfix(l1_mm=f"{l1.item() * 100:.2f}", surf_mm=f"{sharp:.2f}")
        if (step + 1) % cfg.checkpoint_every == 0 or step + 1 == cfg.steps:
            _save_checkpoint(ckpt, model, codes, opt, step + 1, history, cfg)
    bar.close()
    return {"history": history, "model": model, "codes": codes.weight.detach().clone()}


def _save_checkpoint(path, model, codes, opt, step, history, cfg):
    tmp = path.with_name(path.name + ".tmp-ckpt")
    torch.save({"model": model.state_dict(), "codes": codes.state_dict(),
                "opt": opt.state_dict(), "step": step, "history": json.dumps(history),
                "config": json.dumps(asdict(cfg))}, tmp)
    tmp.replace(path)


@dataclass(frozen=True, eq=False)
class SurfaceQuery:
    """The true garments' distance fields, for fits that may ask them anywhere (scan fitting).

    Fixed UDF samples hardly see spurious surface: 12 cm of extra hem under a mini skirt
    lies within 1 cm of ~2 % of the uniform samples (an estimate: ~0.02 mm of mean L1).
    Measured on held-out skirt seed 1002: a fit with its hem 12 cm low scored a lower sample
    L1 (0.53 mm) than the queried fit with the right hem (0.58 mm). Asking the true distance
    where the fit currently puts surface makes that surface cost what it costs in the
    Chamfer distance (the skirt's held-out Chamfer 4.34 -> 2.14 mm, same weights).
    """

    box_min: torch.Tensor
    """(G, 3) metres: where to look for the fit's surface, per garment."""
    box_max: torch.Tensor
    """(G, 3)."""
    udf: Callable[[int, np.ndarray], np.ndarray]
    """(garment index, (N, 3) metres) -> (N,) true distance in network units, clipped at
    the cut-off like the samples."""
    every: int = 50
    """Steps between two queries."""
    candidates: int = 131_072
    """Uniform points per garment and query; those the fit puts within ``band`` are asked."""
    band: float = 0.04
    """Network units (4 mm): how close to the fit's surface a candidate must be."""
    batch: int = 1024
    """Queried points per garment and step, drawn from all queries so far."""


@dataclass(frozen=True)
class CodeFitConfig:
    """Adam on z alone (``fit_codes``), the weights frozen."""

    steps: int = 300
    """Adam steps; each draws 2048 of every garment's UDF samples."""
    lr: float = 1e-2
    """Initial learning rate, decayed to a tenth over the steps."""
    lambda_z: float = 1e-4
    """Weight of |z|^2 in the loss."""


@dataclass(frozen=True, eq=False)
class CodeStart:
    """Where ``fit_codes`` starts z for G garments; None parts start from zero."""

    occlusion: torch.Tensor | None = None
    """(G, 2, R, R) body-occlusion images: z_cut starts from the cut encoder's code."""
    z_cut: torch.Tensor | None = None
    """(G, n_cut) starting z_cut when no ``occlusion`` is given."""
    z_style: torch.Tensor | None = None
    """(G, n_style) starting z_style."""


def fit_codes(model: ClusterModel, cluster_verts: torch.Tensor, points: torch.Tensor,
              udf: torch.Tensor, *, start: CodeStart = CodeStart(),
              cfg: CodeFitConfig = CodeFitConfig(),
              query: SurfaceQuery | None = None) -> tuple[torch.Tensor | None, torch.Tensor]:
    """Optimise z (z_cut and z_style) alone for G garments against their UDF samples.

    cluster_verts (G, K, 3), points (G, M, 3), udf (G, M) network units. z starts as
    ``start`` says. With ``query`` the loss adds the L1 on points asked of the true fields
    near the fit's own surface (``SurfaceQuery``), a second term of the same weight. Returns
    (z_cut (G, n_cut) or None, z_style (G, n_style)).
    """
    G = points.shape[0]
    dec = model.spec.decoder
    z_style = (torch.zeros(G, dec.n_z_style) if start.z_style is None
               else start.z_style.clone())
    z_style.requires_grad_(True)
    params = [z_style]
    z_cut = None
    if dec.n_z_cut:
        if start.occlusion is not None:
            with torch.no_grad():
                z_cut = model.z_cut(start.occlusion).clone()
        else:
            z_cut = torch.zeros(G, dec.n_z_cut) if start.z_cut is None else start.z_cut.clone()
        z_cut.requires_grad_(True)
        params.append(z_cut)
    opt = torch.optim.Adam(params, lr=cfg.lr)
    for p in model.parameters():
        p.requires_grad_(False)
    gen = torch.Generator().manual_seed(0)
    n = min(2048, points.shape[1])
    asked = [(torch.zeros(0, 3), torch.zeros(0)) for _ in range(G)]  # per garment
    for step in range(cfg.steps):
        for group in opt.param_groups:
            group["lr"] = cfg.lr * (0.1 ** (step / cfg.steps))
        idx = torch.randint(points.shape[1], (G, n), generator=gen)
        pts = torch.gather(points, 1, idx[..., None].expand(-1, -1, 3))
        target = torch.gather(udf, 1, idx)
        pred = model.udf(cluster_verts, z_cut, z_style, pts)
        reg = (z_style**2).sum(1).mean() + ((z_cut**2).sum(1).mean() if z_cut is not None else 0)
        loss = (pred - target).abs().mean() + cfg.lambda_z * reg
        if query is not None:
            if step % query.every == 0:
                asked = _ask(model, query, cluster_verts, z_cut, z_style, asked, gen)
            if all(len(a[0]) for a in asked):
                q_pts, q_udf = _draw_asked(asked, query.batch, gen)
                q_pred = model.udf(cluster_verts, z_cut, z_style, q_pts)
                loss = loss + (q_pred - q_udf).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    for p in model.parameters():
        p.requires_grad_(True)
    return (None if z_cut is None else z_cut.detach()), z_style.detach()


def _ask(model: ClusterModel, query: SurfaceQuery, cluster_verts, z_cut, z_style, asked, gen):
    """Add to each garment's asked points the candidates within the band of its fit."""
    with torch.no_grad():
        folded = FoldedDecoder.from_network(model.decoder, cluster_verts, z_cut, z_style)
    out = []
    for g, (old_pts, old_udf) in enumerate(asked):
        lo, hi = query.box_min[g], query.box_max[g]
        cand = lo + (hi - lo) * torch.rand(query.candidates, 3, generator=gen)
        with torch.no_grad():
            pred = folded.udf_fn(g)(cand)  # chunked, (candidates,)
        near = cand[pred < query.band]
        d = torch.as_tensor(query.udf(g, near.numpy()), dtype=torch.float32)
        out.append((torch.cat([old_pts, near]), torch.cat([old_udf, d])))
    return out


def _draw_asked(asked, batch: int, gen):
    """(G, batch, 3), (G, batch): a draw with replacement from each garment's asked points."""
    pts, udf = [], []
    for a_pts, a_udf in asked:
        j = torch.randint(len(a_pts), (batch,), generator=gen)
        pts.append(a_pts[j])
        udf.append(a_udf[j])
    return torch.stack(pts), torch.stack(udf)


def latent_summary(model: ClusterModel, data: GarmentSamples, codes: torch.Tensor) -> dict:
    """Latent mean/std of z_style and z_cut over the training set, and z_cut's PCA."""
    out = {"z_style_mean": codes.mean(0), "z_style_std": codes.std(0)}
    if model.cut_encoder is not None:
        with torch.no_grad():
            zc = model.z_cut(torch.from_numpy(data.occlusion))
        out.update(z_cut_mean=zc.mean(0), z_cut_std=zc.std(0))
        centred = zc - zc.mean(0)
        _, s, vh = torch.linalg.svd(centred, full_matrices=False)
        out.update(z_cut_pca=vh, z_cut_pca_var=s**2 / max(len(zc) - 1, 1))
    return out


def prototype_codes(model: ClusterModel, cluster: str, seed: int = 0,
                    sampling: SamplingConfig | None = None) -> dict[str, dict]:
    """z of each named prototype of the cluster, on the average body (UDF samples drawn with
    ``sampling``, default ``SamplingConfig()``)."""
    from smplicit.synth.garment_params import PROTOTYPES
    from smplicit.synth.garments import make_garment

    body = build_body_model()
    spec = model.spec
    shape = body.default_shape(1)
    cverts, lo, hi = body_geometry(body, spec, shape)
    sampling = sampling or SamplingConfig()
    region = body_region_points(body, spec, shape) if sampling.body_fraction > 0 else None
    imager = OcclusionImager(body, spec)
    rng = np.random.default_rng(seed)
    names, meshes, occlusions = [], [], []
    for name, params in PROTOTYPES.items():
        if params.cluster != cluster:
            continue
        g = make_garment(body, shape, cluster, params)
        meshes.append(garment_vertices(g, spec))
        occlusions.append(imager(g.covered_body_vertices))
        names.append(name)
    if not names:
        return {}
    samples = []
    for j, (v, f) in enumerate(meshes):
        probes = None
        if sampling.probe_fraction > 0:  # the other prototypes of the cluster are the probes
            others = [m for k, m in enumerate(meshes) if k != j] or [(v, f)]
            probes = probe_surface_points(others, PROBE_POOL, rng)
        samples.append(udf_samples(v, f, (lo, hi), sampling, rng, body_points=region,
                                   probe_points=probes))
    n = len(names)
    # All prototypes of the cluster are fitted in one batch.
    occlusion = torch.from_numpy(np.stack(occlusions)) if model.cut_encoder is not None else None
    z_cut, z_style = fit_codes(
        model, torch.from_numpy(cverts)[None].expand(n, -1, -1),
        torch.from_numpy(np.stack([s[0] for s in samples])),
        torch.from_numpy(np.stack([s[1] for s in samples])),
        start=CodeStart(occlusion=occlusion), cfg=CodeFitConfig(steps=200))
    return {name: {"z_cut": None if z_cut is None else z_cut[i].tolist(),
                   "z_style": z_style[i].tolist()} for i, name in enumerate(names)}


def export_weights(model: ClusterModel, latents: dict, prototypes: dict, history: list,
                   cfg: TrainConfig, path: Path) -> None:
    """Write the shipped weights: plain tensors + JSON (loadable with weights_only=True)."""
    payload = {
        "format": "smplicit-cluster-weights/1",
        "cluster": cfg.cluster,
        "decoder": {k: v.detach().clone() for k, v in model.decoder.state_dict().items()},
        "cut_encoder": ({k: v.detach().clone() for k, v in model.cut_encoder.state_dict().items()}
                        if model.cut_encoder is not None else {}),
        "latents": {k: v.detach().clone() for k, v in latents.items()},
        "prototypes": json.dumps(prototypes),
        "train_config": json.dumps(asdict(cfg)),
        "history": json.dumps(history[-5:]),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp-export")
    torch.save(payload, tmp)
    tmp.replace(path)
