"""Fitting one garment's latent code to its scan points, the body fixed (paper Sec. 4.3).

Queries are drawn around the scan in the cluster's canonical pose: scan points inside the
cluster's box (the garment's own and the others near it: bare skin beyond a sleeve, the legs
under a hem) pulled back through the body (``unskin_points``), each moved by Gaussian
offsets of ``offsets`` metres; and points of the box posed forward that land near the
garment (``forward_candidates``: pulling back is ambiguous far from the body). Each query
is posed (``skin_points``, the rule that poses the meshes) and asked its distance to the
garment's scan points there (``scan.targets``). Adam then fits z so that the decoder's distance at the canonical
query, C(P_beta(q), z), equals that target (L1, network units), plus ``lambda_z`` |z|^2.

As in the held-out evaluation (``train.SurfaceQuery``): fixed queries hardly see spurious
surface far from the scan (a hem hanging too low, sleeves too long), so every
``ask_every`` iterations the current code is meshed coarsely and its vertices are asked
too: surface where the scan has none then costs what it costs. The same mesh gives the
reverse, surface the scan has and the code lacks, a gradient the clipped distances cannot:
a linear surrogate of the scan-to-mesh Chamfer distance (``scan.pull.SurfacePull``).

Starts (as ``smplicit.fitting`` does for images): the mean, the cluster's prototypes and
``draws`` codes from the latent statistics are scored on a share of the queries; the
``race_starts`` best run Adam side by side for ``race_iterations``, the best goes on.

The canonical queries never move while z does, so the decoder's z-independent point
branch is computed once (``point_features``); each step runs only fc0's z-dependent bias
and fc1..fc4 (``trunk_udf``), tested against ``SMPLicit.forward``.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

from smplicit.core.model import GarmentCode, SMPLicit
from smplicit.core.network import UDF_UNITS_PER_METRE
from smplicit.core.udf_eval import FoldedDecoder
from smplicit.scan.targets import GarmentPoints, SceneIndex, TargetConfig, garment_targets


@dataclass(frozen=True)
class GarmentFitConfig:
    """Fitting z of one garment to its scan points."""

    iterations: int = 80
    """Adam iterations in all (the race's included); 240 fitted no better on the tuning
    scans (``docs/scan_fitting.md``)."""
    lr: float = 0.03
    """Initial learning rate of z."""
    final_lr: float = 0.003
    """Learning rate at the last iteration (exponential decay)."""
    lambda_z: float = 1e-4
    """Weight of |z|^2 (network units of L1 per unit of z^2)."""
    centres: int = 5000
    """Scan points (inside the cluster's box) the queries are drawn around; half of them,
    at most, the garment's own."""
    offsets: tuple[float, ...] = (0.0, 0.004, 0.012, 0.03)
    """Standard deviations of the Gaussian offsets of the queries, metres: one query per
    centre and value (0: on the point)."""
    forward_candidates: int = 100_000
    """Uniform points in the cluster's canonical box posed forward (``forward_queries``)."""
    forward_queries: int = 6000
    """Of those, queries kept: the ones within ``forward_band`` of the garment's scan
    points first, then others at random."""
    forward_band: float = 0.03
    """Metres (posed) within which a forward candidate counts as near the garment."""
    batch: int = 3000
    """Fixed queries per iteration (a random subset)."""
    ask_every: int = 10
    """Iterations between two meshings of the current code whose vertices are asked (and
    that refresh the Chamfer pull)."""
    ask_resolution: int = 64
    """Grid of those meshings (``SMPLicit.mesh_canonical``)."""
    ask_points: int = 2000
    """Vertices asked per meshing (a random subset); asked points join the draw."""
    ask_batch: int = 1000
    """Asked queries per iteration."""
    chamfer_weight: float = 3.0
    """Weight of the Chamfer pull (``scan.pull``) that each meshing also gives: the
    clipped L1 has no gradient where the field is saturated, so surface the code lacks
    (a hem too short) is only reached through it. On the tuning scans 3 took long pants
    from 4.6 to 2.8 mm and skirts from 126 to 15 mm, upper garments from 2.3 to 2.5 mm;
    10 was unstable (``docs/scan_fitting.md``)."""
    chamfer_vertices: int = 1500
    """Mesh vertices (of those nearest to some scan point) the pull acts on."""
    draws: int = 24
    """Codes drawn from the cluster's latent statistics and scored as starts."""
    score_queries: int = 2000
    """Queries the starts are scored on."""
    race_starts: int = 3
    """Best-scored starts that run Adam side by side."""
    race_iterations: int = 20
    """Iterations of the race; then the best start goes on alone."""
    race_by_coverage: bool = True
    """The race's winner is the racer whose coarse mesh is nearest the garment's scan points
    (mean scan-to-mesh distance, plus its L1), not the lowest L1 alone: the clipped L1 barely
    tells a long skirt from a knee-length one, the points beyond the hem do."""
    always_race: tuple[str, ...] = ("coverage",)
    """Starts that race whatever their score: the one read off the scan's coverage
    (``scan.cut``; the score, an L1 clipped at 1 cm, cannot tell a hem 10 cm off from
    one 40 cm off)."""
    coverage_draws: int = 8
    """Codes drawn around the coverage start (half a latent std) and scored too."""
    seed: int = 0
    """Seed of the queries, draws and batches."""


@dataclass
class GarmentCodeFit:
    """The fitted code of one garment and its data term."""

    code: GarmentCode
    loss_mm: float
    """Final mean |C - target| over the fixed queries, millimetres."""
    start: str
    """The start it came from (mean, a prototype name, or ``draw k``)."""
    num_queries: int
    """Fixed queries the scan knew about."""


# -- decoder pieces -------------------------------------------------------------------------


@contextmanager
def frozen(net: torch.nn.Module):
    """The network's parameters without gradient for the duration (z alone is fitted; the
    weights' gradients would cost a second backward pass)."""
    flags = [p.requires_grad for p in net.parameters()]
    for p in net.parameters():
        p.requires_grad_(False)
    try:
        yield net
    finally:
        for p, f in zip(net.parameters(), flags):
            p.requires_grad_(f)


@dataclass(frozen=True, eq=False)
class TrunkConstants:
    """A frozen decoder on one body: the z-independent point branch and trunk."""

    point: tuple[torch.Tensor, ...]
    """W0 (3, 128), b0 (128,), W1 (128, 256), b1 (256,), W2 (256, 312)."""
    fc0_weight: torch.Tensor
    """(312, 128 + 256 + n_z_cut) fc0's effective weight."""
    layers: tuple[tuple[torch.Tensor, torch.Tensor], ...]
    """fc1..fc3 as ((in, out) weight, (1, out) bias)."""
    out_weight: torch.Tensor
    out_bias: torch.Tensor


def trunk_constants(net, cluster_verts: torch.Tensor) -> TrunkConstants:
    """Constants of ``net`` on the body whose P_beta vertices are cluster_verts (1, K, 3)."""
    dec = net.cfg
    with torch.no_grad():
        z_cut = torch.zeros(1, dec.n_z_cut) if dec.n_z_cut else None
        f = FoldedDecoder.from_network(net, cluster_verts, z_cut, torch.zeros(1, dec.n_z_style))
        return TrunkConstants(
            (f.weights_t[0], f.biases[0][0], f.weights_t[1], f.biases[1][0], f.weights_t[2]),
            net.fc0.weight()[:, :, 0].clone(),
            tuple(zip(f.weights_t[3:], f.biases[3:])), f.out_weight, f.out_bias)


def point_features(const: TrunkConstants, points: torch.Tensor) -> torch.Tensor:
    """fc0's point input (N, 312) at canonical points (N, 3), without its z-dependent bias."""
    w0, b0, w1, b1, w2 = const.point
    with torch.no_grad():
        return torch.relu(torch.relu(points @ w0 + b0) @ w1 + b1) @ w2


def trunk_udf(net, const: TrunkConstants, z_cut: torch.Tensor | None, z_style: torch.Tensor,
              features: torch.Tensor) -> torch.Tensor:
    """UDF (B, N) network units of B codes at N points given by their features (N, 312);
    differentiable w.r.t. z (call inside ``frozen(net)``). z_cut (B, n_z_cut) or None,
    z_style (B, n_z_style)."""
    z_cut = net.check_codes(z_cut, z_style)
    n_style, n_point = net.fc0_cloth.out_features, net.fc1_query.out_features
    w = const.fc0_weight
    bias = (net.fc0.bias + net.style_features(z_style) @ w[:, :n_style].T
            + z_cut @ w[:, n_style + n_point:].T)  # (B, 312)
    h = torch.relu(features[None] + bias[:, None])
    for w_t, b in const.layers:
        h = torch.relu(h @ w_t + b[:, None])
    return h @ const.out_weight + const.out_bias


# -- queries --------------------------------------------------------------------------------


def mirror_left(points: torch.Tensor, cluster: str) -> torch.Tensor:
    """Shoes: the model is the left shoe; right-foot points (x < 0) are read mirrored."""
    if cluster != "shoes":
        return points
    return torch.where(points[:, :1] < 0, points * points.new_tensor([-1.0, 1.0, 1.0]), points)


@dataclass(frozen=True, eq=False)
class QuerySet:
    """Canonical queries that the scan knows about, with targets."""

    canonical: torch.Tensor
    """(M, 3) canonical frame metres (shoes: already mirrored to the left foot)."""
    features: torch.Tensor
    """(M, 312) their point features."""
    target: torch.Tensor
    """(M,) target distance, network units."""
    posed: torch.Tensor
    """(M, 3) the queries in the posed (world) frame, metres: what the targets measure."""
    skin_weights: torch.Tensor
    """(M, 24) the skinning weights that posed them (their nearest canonical body vertex's),
    so that a changed body can pull the same posed queries back (``scan.joint``)."""


@dataclass(frozen=True, eq=False)
class GarmentOnBody:
    """One garment's decoder on the fitted body: what its queries and its fit are made on."""

    model: SMPLicit
    cluster: str
    """The decoder's cluster (``GARMENT_MODELS[garment_class]``)."""
    garment_class: str
    """The garment's class (``GARMENT_CLASSES``), the label its scan points carry."""
    shape: torch.Tensor
    """(1, S) the body's shape parameters."""
    const: TrunkConstants
    """``trunk_constants`` of the cluster's decoder on the body of ``shape``."""


def make_queries(canonical: np.ndarray, garment: GarmentOnBody, posed_body,
                 scan_points: GarmentPoints, scene: SceneIndex,
                 tcfg: TargetConfig) -> QuerySet:
    """Pose canonical points (M, 3) with the body (``posed_body``, B = 1), ask their targets
    of the garment's scan points, keep the known ones."""
    from smplicit.body.lbs import apply_transforms, blend_transforms
    from smplicit.body.skinning import point_weights, relative_transforms

    model, cluster = garment.model, garment.cluster
    spec = model.spec(cluster)
    with torch.no_grad():
        src = model.body.canonical(garment.shape, spec.canonical_pose)
        points = torch.from_numpy(canonical).float()[None]
        # skin_points' rule (closest canonical vertex), with the weights kept.
        weights = point_weights(points, src.vertices, model.body.weights)  # (1, M, 24)
        rel = relative_transforms(src.transforms, posed_body.transforms)
        posed = apply_transforms(points, blend_transforms(weights, rel))[0]
    target, known = garment_targets(posed.numpy(), garment.garment_class, scan_points, scene,
                                    tcfg)
    keep = torch.from_numpy(known)
    pts = mirror_left(points[0, keep], cluster)
    return QuerySet(pts, point_features(garment.const, pts),
                    torch.from_numpy(target[known]) * UDF_UNITS_PER_METRE,
                    posed[keep], weights[0, keep])


def query_centres(canonical_scan: np.ndarray, is_garment: np.ndarray, box: tuple,
                  n: int, rng: np.random.Generator) -> np.ndarray:
    """(n', 3) centres: scan points (canonical (N, 3)) inside the box (lo, hi), at most
    half of them the garment's own (is_garment (N,) bool), the rest the others in it."""
    lo, hi = (np.asarray(b, np.float64) for b in box)
    inside = np.all((canonical_scan >= lo) & (canonical_scan <= hi), axis=1)
    own = np.flatnonzero(inside & is_garment)
    other = np.flatnonzero(inside & ~is_garment)
    n_other = min(len(other), n // 2)
    n_own = min(len(own), n - n_other)
    pick = np.concatenate([rng.choice(own, n_own, replace=False),
                           rng.choice(other, n_other, replace=False)])
    return canonical_scan[pick]


def forward_candidates(model: SMPLicit, cluster: str, shape: torch.Tensor, posed_body,
                       garment: GarmentPoints, cfg: GarmentFitConfig,
                       rng: np.random.Generator) -> np.ndarray:
    """(n, 3) canonical queries found forward: uniform points of the cluster's box, posed by
    the skinning rule the meshes are posed by, kept by their posed distance to the garment
    (``forward_band``; others fill up to ``forward_queries``). Unlike pulled-back scan points
    these need no inverse skinning, which is ambiguous far from the body (a flared skirt
    over a leg swung forward)."""
    lo, hi = (b.numpy().astype(np.float64) for b in model.box(cluster, shape))
    cand = lo + (hi - lo) * rng.random((cfg.forward_candidates, 3))
    with torch.no_grad():
        src = model.body.canonical(shape, model.spec(cluster).canonical_pose)
        posed = model.body.skin_points(torch.from_numpy(cand).float()[None], src,
                                       posed_body)[0].numpy()
    d, _ = garment.tree.query(posed, workers=1)
    near = np.flatnonzero(d < cfg.forward_band)
    far = np.flatnonzero(d >= cfg.forward_band)
    near = rng.permutation(near)[:cfg.forward_queries]
    far = rng.permutation(far)[:max(cfg.forward_queries - len(near), cfg.forward_queries // 4)]
    return cand[np.concatenate([near, far])]


def offset_queries(centres: np.ndarray, offsets: tuple[float, ...],
                   rng: np.random.Generator) -> np.ndarray:
    """(len(offsets) * C, 3): each centre (C, 3) moved by a Gaussian of each std."""
    return np.concatenate([centres + rng.normal(0.0, s, centres.shape) for s in offsets])


# -- the fit --------------------------------------------------------------------------------


def start_codes(model: SMPLicit, cluster: str, garment_class: str, draws: int,
                seed: int, coverage: GarmentCode | None = None,
                coverage_draws: int = 0) -> list[tuple[str, GarmentCode]]:
    """(name, code) of the starts: the mean, the prototypes and ``draws`` latent draws, and
    the ``coverage`` start with ``coverage_draws`` draws around it. A coat is an open upper
    garment: it starts from the open jacket and draws around it."""
    weights = model.cluster(cluster)
    protos = [model.prototype(n) for n in weights.prototypes]
    if garment_class == "coat":
        protos = [p for p in protos if p.name == "open-jacket"] or protos
    starts = [(p.name, p) for p in protos]
    if garment_class != "coat":
        starts.insert(0, ("mean", model.mean_code(cluster)))
    if "z_style_mean" in weights.latents:
        gen = torch.Generator().manual_seed(seed)
        around = starts[0][1] if garment_class == "coat" else None
        starts += [(f"draw {k}", model.sample(cluster, gen, around=around)) for k in range(draws)]
        if coverage is not None:
            starts.append(("coverage", coverage))
            starts += [(f"coverage draw {k}", model.sample(cluster, gen, 0.5, around=coverage))
                       for k in range(coverage_draws)]
    return starts


def _stack(codes: list[GarmentCode]):
    z_style = torch.stack([c.z_style.float() for c in codes])
    z_cut = None if codes[0].z_cut is None else torch.stack([c.z_cut.float() for c in codes])
    return z_cut, z_style


def fit_code(garment: GarmentOnBody, fixed: QuerySet, ask, cfg: GarmentFitConfig,
             starts: list[tuple[str, GarmentCode]], uncovered=None) -> GarmentCodeFit:
    """Fit z of one garment to ``fixed`` queries (and those ``ask(code)`` returns for a code's
    coarse mesh, a ``QuerySet`` or None), from the best of ``starts`` (``start_codes``).
    ``uncovered(code)``: mm from the scan points to the code's coarse mesh (the race's judge
    with ``race_by_coverage``)."""
    cluster, garment_class, const = garment.cluster, garment.garment_class, garment.const
    net = garment.model.cluster(cluster).decoder
    gen = torch.Generator().manual_seed(cfg.seed)
    m = len(fixed.target)
    if m == 0:
        raise ValueError(f"{garment_class}: no query the scan knows about")
    with frozen(net), torch.no_grad():
        pick = torch.randperm(m, generator=gen)[:cfg.score_queries]
        z_cut, z_style = _stack([c for _, c in starts])
        scores = (trunk_udf(net, const, z_cut, z_style, fixed.features[pick])
                  - fixed.target[pick]).abs().mean(1)
    order = torch.argsort(scores)[:cfg.race_starts].tolist()
    # A start read off the scan's coverage races whatever its score (``scan.cut``).
    for k, (name, _) in enumerate(starts):
        if name in cfg.always_race and k not in order:
            order[-1] = k
    names = [starts[i][0] for i in order]
    z_cut, z_style = _stack([starts[i][1] for i in order])
    params = [z_style.requires_grad_(True)] + ([] if z_cut is None else [z_cut.requires_grad_(True)])
    opt = torch.optim.Adam(params, lr=cfg.lr)
    asked: QuerySet | None = None
    pull = None  # the latest SurfacePull (scan.pull), refreshed at each meshing
    n_iter = max(cfg.iterations, cfg.race_iterations)
    with frozen(net):
        for it in range(n_iter):
            for g in opt.param_groups:
                g["lr"] = cfg.lr * (cfg.final_lr / cfg.lr) ** (it / max(n_iter - 1, 1))
            if it == cfg.race_iterations and z_style.shape[0] > 1:
                with torch.no_grad():
                    final = (trunk_udf(net, const, z_cut, z_style, fixed.features)
                             - fixed.target).abs().mean(1)
                if cfg.race_by_coverage and uncovered is not None:
                    final = final / UDF_UNITS_PER_METRE * 1000 + torch.tensor(
                        [uncovered(_code(cluster, z_cut, z_style, b, names[b]))
                         for b in range(len(names))])
                best = int(torch.argmin(final))
                names = [names[best]]
                z_style = z_style.detach()[best:best + 1].clone().requires_grad_(True)
                z_cut = None if z_cut is None else z_cut.detach()[best:best + 1].clone(
                ).requires_grad_(True)
                opt = torch.optim.Adam([z_style] + ([] if z_cut is None else [z_cut]),
                                       lr=opt.param_groups[0]["lr"])
            if cfg.ask_every and it % cfg.ask_every == cfg.ask_every - 1 and z_style.shape[0] == 1:
                new, pull = ask(_code(cluster, z_cut, z_style, 0, names[0]))
                asked = _join(asked, new)
            idx = torch.randint(m, (min(cfg.batch, m),), generator=gen)
            u = trunk_udf(net, const, z_cut, z_style, fixed.features[idx])
            loss = (u - fixed.target[idx]).abs().mean(1)
            if asked is not None and len(asked.target):
                j = torch.randint(len(asked.target), (cfg.ask_batch,), generator=gen)
                u_a = trunk_udf(net, const, z_cut, z_style, asked.features[j])
                loss = loss + (u_a - asked.target[j]).abs().mean(1)
            if pull is not None and cfg.chamfer_weight > 0:
                loss = loss + cfg.chamfer_weight * (
                    trunk_udf(net, const, z_cut, z_style, pull.features) * pull.weight).sum(1)
            reg = (z_style ** 2).sum(1) + (0 if z_cut is None else (z_cut ** 2).sum(1))
            opt.zero_grad()
            (loss + cfg.lambda_z * reg).sum().backward()
            opt.step()
        with torch.no_grad():
            final = (trunk_udf(net, const, z_cut, z_style, fixed.features)
                     - fixed.target).abs().mean(1)
    best = int(torch.argmin(final))
    return GarmentCodeFit(_code(cluster, z_cut, z_style, best, names[best]),
                          float(final[best]) / UDF_UNITS_PER_METRE * 1000, names[best], m)


def _code(cluster, z_cut, z_style, b, name) -> GarmentCode:
    return GarmentCode(cluster, None if z_cut is None else z_cut.detach()[b].clone(),
                       z_style.detach()[b].clone(), name)


def _join(a: QuerySet | None, b: QuerySet | None) -> QuerySet | None:
    if a is None or b is None:
        return a or b
    return QuerySet(*(torch.cat([getattr(a, f), getattr(b, f)])
                      for f in ("canonical", "features", "target", "posed", "skin_weights")))
