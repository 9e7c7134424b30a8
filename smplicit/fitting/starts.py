"""Starting codes of a garment: its candidates (mean, prototypes, searched draws or the
regressed code), their ranking on shares of its rays, and the best starts to race."""

from __future__ import annotations

import dataclasses

import torch

from smplicit.body import BodyOutput
from smplicit.core.model import GarmentCode, SMPLicit
from smplicit.core.precision import resolve_dtype
from smplicit.fitting.config import FitConfig
from smplicit.fitting.decoder import decoder_trunk
from smplicit.fitting.objective import fit_loss
from smplicit.fitting.problem import FitProblem, GarmentTarget
from smplicit.geometry.camera import Camera


def start_candidates(model: SMPLicit, target: GarmentTarget, cfg: FitConfig, seed: int,
                     regressed: GarmentCode | None = None) -> tuple[list[GarmentCode], bool]:
    """Starting codes of one garment: the open jacket, its ``coat_sleeve_starts`` and the
    ``regressed`` code with draws around it (``cfg.coat_regress``) for a coat; otherwise the
    mean, the prototypes and, for ``cfg.search_clusters``, the
    ``regressed`` code where there is one (``cfg.start: regress``), else ``cfg.search_codes``
    draws from the latent statistics (seeded). Also whether there is more than one start
    worth racing (sleeve variants, draws, the regressed code, or ``cfg.race_prototypes``)."""
    weights = model.cluster(target.cluster)
    if target.garment_class == "coat" and "open-jacket" in weights.prototypes:
        jacket = model.prototype("open-jacket")
        cands = [jacket]
        if cfg.coat_sleeve_starts and "z_cut_pca" in weights.latents:
            # Its sleeves shortened and lengthened (the first z_cut direction moves the
            # sleeves): from long sleeves alone Adam never reaches a sleeveless open shirt.
            cands += [model.pca_edit(jacket, 0, a) for a in cfg.coat_sleeve_starts]
        if regressed is not None:  # cfg.coat_regress: the cut read off the coat's mask too
            cands += [regressed] + _draws_around(model, regressed, cfg, seed)
        return cands, len(cands) > 1
    cands = [model.mean_code(target.cluster)]
    if cfg.init_from_prototypes:
        cands += [model.prototype(n) for n in weights.prototypes]
    if regressed is not None:
        return [regressed] + cands + _draws_around(model, regressed, cfg, seed), True
    if (cfg.search_codes > 0 and target.cluster in cfg.search_clusters
            and "z_style_std" in weights.latents):
        gen = torch.Generator().manual_seed(seed)
        for i in range(cfg.search_codes):
            code = model.sample(target.cluster, generator=gen)
            cands.append(GarmentCode(code.cluster, code.z_cut, code.z_style, f"search{i}"))
        return cands, True
    return cands, cfg.race_prototypes and len(cands) > 1


def _draws_around(model: SMPLicit, regressed: GarmentCode, cfg: FitConfig,
                  seed: int) -> list[GarmentCode]:
    """``cfg.regress_draws`` codes drawn ``cfg.regress_spread`` standard deviations around the
    regressed one (seeded)."""
    gen = torch.Generator().manual_seed(seed)
    draws = []
    for i in range(cfg.regress_draws):
        code = model.sample(regressed.cluster, gen, cfg.regress_spread, around=regressed)
        draws.append(GarmentCode(code.cluster, code.z_cut, code.z_style, f"regressed~{i}"))
    return draws


def regressed_starts(model: SMPLicit, shape, posed: BodyOutput, camera: Camera,
                     target: GarmentTarget, cfg: FitConfig) -> GarmentCode | None:
    """The start regressor's code for a garment, where ``cfg.start`` asks for one and the
    cluster has a regressor (for a coat only with ``cfg.coat_regress``)."""
    if (cfg.start != "regress" or target.cluster not in cfg.search_clusters
            or (target.garment_class == "coat" and not cfg.coat_regress)):
        return None
    start = model.cluster(target.cluster).start
    if start is None:
        return None
    return start.predict(model, shape, posed, camera, target.positive, target.negative)


def problem_subset(problem: FitProblem, fraction: float, seed: int) -> FitProblem:
    """The problem restricted to a random share of its rays (all of a kept ray's points)."""
    n_rays = int(problem.pixel.max()) + 1
    if fraction >= 1.0 or n_rays < 20:
        return problem
    gen = torch.Generator().manual_seed(seed)
    keep_ray = torch.rand(n_rays, generator=gen) < fraction
    keep = keep_ray[problem.pixel]
    if not (keep & problem.is_positive).any():
        return problem
    # Renumber the kept rays densely: fit_loss sizes its per-ray minima by the largest index.
    new_index = torch.cumsum(keep_ray.long(), 0) - 1
    return dataclasses.replace(
        problem, canon_points=problem.canon_points[keep], pixel=new_index[problem.pixel[keep]],
        is_positive=problem.is_positive[keep], features=problem.features[keep],
        uv=problem.uv[keep.numpy()], mirrored=problem.mirrored[keep])


def start_losses(net, problem: FitProblem, cands: list[GarmentCode], cfg: FitConfig,
                 chunk: int = 8) -> torch.Tensor:
    """Data term of each candidate code on ``problem`` (len(cands),), forward only.

    In ``FitConfig.search_dtype``: this ranking of a hundred codes on every ray is most of a
    search's cost, and it only has to order codes.
    """
    out = []
    dtype = resolve_dtype(cfg.search_dtype)
    with torch.no_grad():
        features = problem.features.to(dtype)
        for i in range(0, len(cands), chunk):
            zc, zs = code_tensors(cands[i:i + chunk])
            out.append(fit_loss(decoder_trunk(net, problem.cluster_verts, zc, zs, features, dtype),
                                problem, cfg))
    return torch.cat(out)


def best_starts(net, problem: FitProblem, ranking: FitProblem | None,
                cands: list[GarmentCode], cfg: FitConfig,
                seed: int = 0) -> tuple[list[int], float]:
    """Indices of the starting codes, best first, and the best's data term on all the rays.
    Without a search (``ranking`` None): the one best candidate on all the rays. With one:
    the ``cfg.race_starts`` best on the ``ranking`` share of the rays (after a first screening
    of every code on ``cfg.screen_ray_fraction`` of the rays, seeded by ``seed``); the race
    that follows (on the ranking rays) decides among them."""
    if ranking is None:
        losses = start_losses(net, problem, cands, cfg)
        return [int(losses.argmin())], float(losses.min())
    pool = list(range(len(cands)))
    if 0 < cfg.screen_ray_fraction < cfg.search_ray_fraction and len(cands) > cfg.screen_keep:
        screen = problem_subset(ranking, cfg.screen_ray_fraction / cfg.search_ray_fraction, seed)
        pool = [int(i) for i in start_losses(net, screen, cands, cfg).argsort()[:cfg.screen_keep]]
    ranked = start_losses(net, ranking, [cands[i] for i in pool], cfg).argsort()
    starts = [pool[int(i)] for i in ranked[:max(cfg.race_starts, 1)]]
    return starts, float(start_losses(net, problem, [cands[starts[0]]], cfg)[0])


def code_tensors(codes: list[GarmentCode]) -> tuple[torch.Tensor | None, torch.Tensor]:
    """(z_cut (B, n_z_cut) or None, z_style (B, n_z_style)) of B codes of one cluster."""
    z_style = torch.stack([c.z_style for c in codes])
    z_cut = None if codes[0].z_cut is None else torch.stack([c.z_cut for c in codes])
    return z_cut, z_style


def stack_codes(codes: list[GarmentCode]) -> tuple[torch.Tensor | None, torch.Tensor]:
    """``code_tensors`` as fresh leaves for Adam."""
    z_cut, z_style = code_tensors(codes)
    return (None if z_cut is None else z_cut.clone().requires_grad_(True),
            z_style.clone().requires_grad_(True))


