"""The joint stage of ``scan.fit``: body and codes refined together (optional).

After the codes are fitted on the fixed body, the body's shape, pose and translation and
every garment's z move together: the body objective of the refinement
(``scan.body.BodyObjective``) plus, per garment, the mean |C(P_beta(q_c), z) - d(q)|
over its fixed queries, where the posed query q is pulled back to the canonical pose by the
*current* body (the same skinning weights, the current transforms:
``q_c = T(theta, beta)^-1 q``) and d(q) is its distance to the garment's scan points, which
no body changes. This is the paper's formulation: a body that misplaces a leg under a skirt
tears the skirt's canonical shape, and only the garment term can tell.

Each step runs the whole decoder with gradients to the points and the body vertices of
P_beta (no precomputed point branch), so it costs several z-only steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from smplicit.body.lbs import apply_transforms, blend_transforms
from smplicit.body.skinning import relative_transforms
from smplicit.core.model import GarmentCode, SMPLicit
from smplicit.core.network import UDF_UNITS_PER_METRE
from smplicit.core.udf_eval import FoldedDecoder
from smplicit.scan.body import BodyFit, BodyObjective, shape_maps
from smplicit.scan.garment import QuerySet, frozen, mirror_left


@dataclass(frozen=True)
class JointFitConfig:
    """The joint refinement of body and codes."""

    iterations: int = 40
    """Adam iterations (0: no joint stage). On the tuning scans 40 took the codes' meshes
    from 2.9 to 2.4 mm scan-to-garment on average (``docs/scan_fitting.md``)."""
    lr: float = 0.01
    """Learning rate of the pose (radians) and translation (metres); the shape's is
    ``BodyFitConfig.shape_lr_factor`` times it."""
    z_lr: float = 0.01
    """Learning rate of z."""
    batch: int = 1500
    """Queries per garment and step."""
    garment_weight: float = 1.0
    """Weight of each garment's mean L1 (metres) beside the body objective (metres)."""
    lambda_z: float = 1e-4
    """Weight of |z|^2, as ``GarmentFitConfig.lambda_z`` (network units of L1)."""
    seed: int = 0


def canonical_queries(posed: torch.Tensor, skin_weights: torch.Tensor, src, dst) -> torch.Tensor:
    """Posed queries (M, 3) back in the canonical pose of the body ``src`` (BodyOutput, B=1)
    from ``dst``, with fixed skinning weights (M, 24); differentiable in both bodies."""
    rel = relative_transforms(src.transforms, dst.transforms)  # canonical -> posed
    forward = blend_transforms(skin_weights[None], rel)  # (1, M, 4, 4)
    return apply_transforms(posed[None], torch.linalg.inv(forward))[0]


def joint_fit(model: SMPLicit, objective: BodyObjective, fit: BodyFit,
              garments: list[tuple[str, QuerySet, GarmentCode]],
              cfg: JointFitConfig) -> tuple[BodyFit, list[GarmentCode]]:
    """Refine the body ``fit`` and the codes of ``garments`` [(cluster, fixed queries, code)]
    together (see the module doc). Returns the new body and codes, in order."""
    if cfg.iterations <= 0 or not garments:
        return fit, [code for _, _, code in garments]
    body = model.body
    to_shape, from_shape = shape_maps(body)
    u = from_shape(fit.shape).clone().requires_grad_(True)
    pose = fit.pose.clone().requires_grad_(True)
    transl = fit.transl.clone().requires_grad_(True)
    codes = [(c.z_cut.clone().requires_grad_(True) if c.z_cut is not None else None,
              c.z_style.clone().requires_grad_(True)) for _, _, c in garments]
    z_params = [t for pair in codes for t in pair if t is not None]
    opt = torch.optim.Adam([{"params": [u], "lr": cfg.lr * objective.cfg.shape_lr_factor},
                            {"params": [pose, transl], "lr": cfg.lr},
                            {"params": z_params, "lr": cfg.z_lr}])
    gen = torch.Generator().manual_seed(cfg.seed)
    nets = [model.cluster(c).decoder for c, _, _ in garments]
    for it in range(cfg.iterations):
        shape = to_shape(u)
        posed = body(shape, pose, transl)
        loss = objective(shape, pose, transl, posed)
        canon = {}
        for (cluster, q, _), (z_cut, z_style), net in zip(garments, codes, nets):
            spec = model.spec(cluster)
            if spec.canonical_pose not in canon:
                canon[spec.canonical_pose] = body.canonical(shape, spec.canonical_pose)
            src = canon[spec.canonical_pose]
            idx = torch.randint(len(q.target), (min(cfg.batch, len(q.target)),), generator=gen)
            points = mirror_left(canonical_queries(q.posed[idx], q.skin_weights[idx], src,
                                                   posed), cluster)
            vidx = model.cluster(cluster).vertex_indices
            if vidx is None:
                vidx = body.vertex_clusters(spec.encode_region, spec.num_clusters)
            with frozen(net):
                folded = FoldedDecoder.from_network(net, src.vertices[:, vidx],
                                                    None if z_cut is None else z_cut[None],
                                                    z_style[None])
                pred = folded.udf(points[None])[0]
            l1 = (pred - q.target[idx]).abs().mean()
            reg = (z_style ** 2).sum() + (0 if z_cut is None else (z_cut ** 2).sum())
            loss = loss + cfg.garment_weight * (l1 + cfg.lambda_z * reg) / UDF_UNITS_PER_METRE
        opt.zero_grad()
        loss.backward()
        opt.step()
    skin, inside = objective.residuals()
    new_fit = BodyFit(to_shape(u).detach(), pose.detach(), transl.detach(),
                      float(loss.detach()), fit.start, skin, inside)
    new_codes = [GarmentCode(code.cluster, None if zc is None else zc.detach().clone(),
                             zs.detach().clone(), code.name)
                 for (_, _, code), (zc, zs) in zip(garments, codes)]
    return new_fit, new_codes
