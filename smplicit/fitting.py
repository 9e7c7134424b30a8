"""Fitting garment codes to a segmented image: the paper's Eq. 2, vectorised.

For one person and one garment: points are sampled around the canonical body in the
cluster's box, posed with the body, projected with the camera; points hidden by a body are
dropped (depth test) and the rest are grouped by pixel. A pixel of the garment's class
contributes the minimum over its points of |C|; a pixel of background or of another class
contributes |C - d_max| for its points; pixels of other people and of classes that may lie
over the garment (a coat over a T-shirt) contribute nothing. Plus lambda |z|^2.

The canonical points never move while z changes, so everything of the decoder that does not
depend on z (fc0_query, fc1_query and fc0's point columns) is computed once per garment; each
iteration runs only fc0's bias, fc1..fc4 over the points. Per-pixel minima are one
``scatter_reduce`` (no loop over pixels).

Shoes: the model describes the left shoe; points of the right foot (x < 0 in the canonical
frame) are evaluated at their mirror image, which is how the right shoe is meshed too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from smplicit.body import BodyModel, BodyOutput
from smplicit.camera import Camera, project_points
from smplicit.clusters import cluster_box, get_spec
from smplicit.model import GarmentCode, SMPLicit
from smplicit.network import UDF_CUTOFF
from smplicit.udf_eval import FoldedDecoder

# How far from the canonical body a garment's surface can be, metres (skirts flare, hair hangs).
REACH = {"upper": 0.12, "pants": 0.12, "skirt": 0.35, "hair": 0.25, "shoes": 0.06}


@dataclass(frozen=True)
class FitConfig:
    """Fitting of the garment codes of one person (paper Eq. 2)."""

    iterations: int = 80
    """Adam iterations."""
    lr: float = 0.03
    """Initial learning rate of z."""
    final_lr: float = 3e-4
    """Learning rate reached at the last iteration (exponential decay)."""
    lambda_z: float = 1e-3
    """Weight of |z|^2."""
    negative_weight: float = 1.0
    """Weight of the background / other-class term."""
    points_per_garment: int = 2500
    """Sample points per garment (after the reach filter)."""
    depth_margin: float = 0.005
    """A point counts as hidden when it is this far (metres) behind a body's surface."""
    min_pixels: int = 30
    """Garments with fewer pixels of their class on the person are not fitted."""
    init_from_prototypes: bool = True
    """Start each garment from its cluster's best prototype (by initial loss); a coat always
    starts from the open jacket."""
    seed: int = 0
    """Seed of the sample points."""


@dataclass
class GarmentTarget:
    """What the image says about one garment of one person.

    positive, negative: (H, W) bool; pixels in neither are unknown.
    """

    garment_class: str
    cluster: str
    positive: np.ndarray
    negative: np.ndarray


@dataclass
class GarmentFit:
    """Result of fitting one garment."""

    garment_class: str
    cluster: str
    z_cut: list[float] | None
    z_style: list[float]
    loss: float
    initial_loss: float
    init: str
    iterations: int
    num_points: int
    num_positive_pixels: int


@dataclass
class _Problem:
    target: GarmentTarget
    canon_points: torch.Tensor  # (N, 3)
    pixel: torch.Tensor  # (N,) int64 flat pixel index
    is_positive: torch.Tensor  # (N,) bool
    features: torch.Tensor  # (N, 312) z-independent part of fc0
    cluster_verts: torch.Tensor  # (1, K, 3)
    uv: np.ndarray  # (N, 2) for debug pictures


def sample_canonical_points(body: BodyModel, shape: torch.Tensor, cluster: str, n: int,
                            rng: np.random.Generator) -> tuple[torch.Tensor, BodyOutput]:
    """n points (n, 3) in the cluster's box within REACH of the canonical body."""
    from scipy.spatial import cKDTree

    spec = get_spec(cluster)
    canon = body.canonical(shape, spec.canonical_pose)
    verts = canon.vertices[0]
    lo, hi = cluster_box(spec, verts, body.region_mask(spec.box_region))
    if cluster == "shoes":  # both feet: the box of the left foot and its mirror image
        lo = torch.stack([-hi[0], lo[1], lo[2]])
    region = verts[body.region_mask(spec.box_region + spec.encode_region)].numpy()
    tree = cKDTree(region)
    kept = []
    total = 0
    while total < n:
        cand = rng.uniform(lo.numpy(), hi.numpy(), (4 * n, 3)).astype(np.float32)
        d, _ = tree.query(cand, k=1, workers=-1)
        cand = cand[d < REACH[cluster]]
        kept.append(cand)
        total += len(cand)
    return torch.from_numpy(np.concatenate(kept)[:n]), canon


def _point_features(net, cluster_verts: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """z-independent fc0 input of the points: (N, 312). Any z gives the same point branch."""
    dec = net.cfg
    z_style = torch.zeros(1, dec.n_z_style)
    z_cut = torch.zeros(1, dec.n_z_cut) if dec.n_z_cut else None
    with torch.no_grad():
        f = FoldedDecoder.from_network(net, cluster_verts, z_cut, z_style)
        h = torch.relu(points @ f.weights_t[0] + f.biases[0][0])
        h = torch.relu(h @ f.weights_t[1] + f.biases[1][0])
        return h @ f.weights_t[2]  # fc0's point columns, without fc0's (z-dependent) bias


def _trunk(net, cluster_verts, z_cut, z_style, features: torch.Tensor) -> torch.Tensor:
    """UDF (B, N) in network units from precomputed point features (N, 312); grads to z."""
    f = FoldedDecoder.from_network(net, cluster_verts.expand(z_style.shape[0], -1, -1),
                                   z_cut, z_style)
    h = torch.relu(features[None] + f.biases[2][:, None, :])
    for w_t, b in zip(f.weights_t[3:], f.biases[3:]):
        h = torch.relu(h @ w_t + b[:, None, :])
    return h @ f.out_weight + f.out_bias


def _loss(u: torch.Tensor, problem: _Problem, num_pixels: int, cfg: FitConfig) -> torch.Tensor:
    """Eq. 2 for B candidate codes of one garment: u (B, N) -> (B,)."""
    pos = problem.is_positive
    losses = []
    for row in u:
        terms = row.new_zeros(())
        if pos.any():
            mins = torch.full((num_pixels,), float("inf")).scatter_reduce(
                0, problem.pixel[pos], row[pos].abs(), reduce="amin", include_self=True)
            terms = terms + mins[torch.isfinite(mins)].mean()
        if (~pos).any():
            terms = terms + cfg.negative_weight * (row[~pos] - UDF_CUTOFF).abs().mean()
        losses.append(terms)
    return torch.stack(losses)


def build_problem(model: SMPLicit, shape, posed: BodyOutput, target: GarmentTarget,
                  camera: Camera, depth: np.ndarray, cfg: FitConfig,
                  rng: np.random.Generator) -> _Problem | None:
    """Sample, pose, project and depth-test the points of one garment; None if none land."""
    body = model.body
    H, W = depth.shape
    with torch.no_grad():
        pts, canon = sample_canonical_points(body, shape, target.cluster, cfg.points_per_garment,
                                             rng)
        world = body.skin_points(pts[None], canon, posed)
        uv, z = project_points(world, camera)
    uv, z = uv[0].numpy(), z[0].numpy()
    col, row = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    inside = (z > 0) & (col >= 0) & (col < W) & (row >= 0) & (row < H)
    col, row = np.clip(col, 0, W - 1), np.clip(row, 0, H - 1)
    visible = inside & (z <= depth[row, col] + cfg.depth_margin)
    pos = target.positive[row, col] & visible
    neg = target.negative[row, col] & visible
    keep = pos | neg
    if not pos.any():
        return None
    pts = pts[torch.from_numpy(keep)]
    if target.cluster == "shoes":  # right-foot points read the left shoe's field, mirrored
        pts = pts * torch.where(pts[:, :1] < 0, torch.tensor([-1.0, 1, 1]), torch.ones(3))
    weights = model.cluster(target.cluster)
    cverts = model.cluster_verts(target.cluster, shape)
    return _Problem(
        target=target, canon_points=pts, pixel=torch.from_numpy((row * W + col)[keep]),
        is_positive=torch.from_numpy(pos[keep]),
        features=_point_features(weights.decoder, cverts, pts), cluster_verts=cverts,
        uv=uv[keep],
    )


def _candidates(model: SMPLicit, target: GarmentTarget, cfg: FitConfig) -> list[GarmentCode]:
    weights = model.cluster(target.cluster)
    if target.garment_class == "coat" and "open-jacket" in weights.prototypes:
        return [model.prototype("open-jacket")]
    cands = [model.mean_code(target.cluster)]
    if cfg.init_from_prototypes:
        cands += [model.prototype(n) for n in weights.prototypes]
    return cands


def fit_person(model: SMPLicit, shape: torch.Tensor, posed: BodyOutput,
               targets: list[GarmentTarget], camera: Camera, depth: np.ndarray,
               cfg: FitConfig = FitConfig()) -> tuple[list[GarmentFit], dict]:
    """Fit every garment of one person at once (one Adam over all their codes).

    Args:
        shape (1, S), posed: the person's body; targets: one per garment class to fit;
        camera; depth (H, W) metres of the nearest body surface per pixel (inf where none).
    Returns:
        the fits, and debug data (loss curves, projected points per garment).
    """
    rng = np.random.default_rng(cfg.seed)
    num_pixels = depth.size
    problems = [build_problem(model, shape, posed, t, camera, depth, cfg, rng) for t in targets]
    fits, state = [], []
    for problem in problems:
        if problem is None:
            continue
        net = model.cluster(problem.target.cluster).decoder
        for p in net.parameters():
            p.requires_grad_(False)
        cands = _candidates(model, problem.target, cfg)
        with torch.no_grad():
            zs = torch.stack([c.z_style for c in cands])
            zc = None if cands[0].z_cut is None else torch.stack([c.z_cut for c in cands])
            init_losses = _loss(_trunk(net, problem.cluster_verts, zc, zs, problem.features),
                                problem, num_pixels, cfg)
        best = int(init_losses.argmin())
        z_style = zs[best].clone()[None].requires_grad_(True)
        z_cut = None if zc is None else zc[best].clone()[None].requires_grad_(True)
        state.append((problem, net, z_cut, z_style, cands[best].name, float(init_losses[best])))
    params = [t for s in state for t in (s[2], s[3]) if t is not None]
    curves = [[] for _ in state]
    if params:
        opt = torch.optim.Adam(params, lr=cfg.lr)
        decay = (cfg.final_lr / cfg.lr) ** (1.0 / max(cfg.iterations - 1, 1))
        for it in range(cfg.iterations):
            for g in opt.param_groups:
                g["lr"] = cfg.lr * decay**it
            total = 0.0
            for k, (problem, net, z_cut, z_style, _, _) in enumerate(state):
                u = _trunk(net, problem.cluster_verts, z_cut, z_style, problem.features)
                data = _loss(u, problem, num_pixels, cfg)[0]
                reg = (z_style**2).sum() + ((z_cut**2).sum() if z_cut is not None else 0.0)
                total = total + data + cfg.lambda_z * reg
                curves[k].append(float(data))
            opt.zero_grad(set_to_none=True)
            total.backward()
            opt.step()
    for k, (problem, net, z_cut, z_style, init_name, init_loss) in enumerate(state):
        for p in net.parameters():
            p.requires_grad_(True)
        fits.append(GarmentFit(
            garment_class=problem.target.garment_class, cluster=problem.target.cluster,
            z_cut=None if z_cut is None else z_cut[0].detach().tolist(),
            z_style=z_style[0].detach().tolist(),
            loss=curves[k][-1] if curves[k] else init_loss, initial_loss=init_loss,
            init=init_name, iterations=cfg.iterations, num_points=len(problem.pixel),
            num_positive_pixels=int(problem.target.positive.sum()),
        ))
    debug = {"curves": {s[0].target.garment_class: c for s, c in zip(state, curves)},
             "points": {s[0].target.garment_class: (s[0].uv, s[0].is_positive.numpy())
                        for s in state}}
    return fits, debug
