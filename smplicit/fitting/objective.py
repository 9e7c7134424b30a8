"""The fit's objective: per-ray minima of |C|, the data term of B codes (``fit_loss``), each
ray's nearest point and the data term evaluated only there (``data_term``), and the codes'
prior (``CodePrior``)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from smplicit.core.network import UDF_CUTOFF, UDF_UNITS_PER_METRE
from smplicit.core.precision import resolve_dtype
from smplicit.fitting.config import FitConfig
from smplicit.fitting.decoder import decoder_trunk, point_branch_features
from smplicit.fitting.problem import FitProblem


@dataclass(frozen=True)
class CodePrior:
    """The codes' prior: ``penalty`` is the sum of ((z - mean) * scale)^2 over z_cut and
    z_style. The paper's |z|^2 is mean 0, scale 1; ``latent`` is the cluster's latent mean and
    1 / std; ``start`` is each code's own start, scaled by 1 / std (``FitConfig.prior``)."""

    cut_mean: torch.Tensor | None  # (n_z_cut,) or (B, n_z_cut); None without z_cut
    cut_scale: torch.Tensor | None  # (n_z_cut,)
    style_mean: torch.Tensor  # (n_z_style,) or (B, n_z_style)
    style_scale: torch.Tensor  # (n_z_style,)

    @staticmethod
    def of(latents: dict[str, torch.Tensor], z_cut: torch.Tensor | None, z_style: torch.Tensor,
           kind: str) -> CodePrior:
        """The prior of ``kind`` (``zero``, ``latent`` or ``start``) for the B starting codes
        z_cut (B, n_z_cut) or None, z_style (B, n_z_style). Without latent statistics in
        ``latents`` (official weights) every kind is ``zero``."""
        def part(name: str, z: torch.Tensor | None):
            if z is None:
                return None, None
            n = z.shape[1]
            if kind == "zero" or f"{name}_mean" not in latents:
                return torch.zeros(n), torch.ones(n)
            scale = 1.0 / latents[f"{name}_std"].float().clamp_min(1e-6)
            mean = latents[f"{name}_mean"].float() if kind == "latent" else z.detach().clone()
            return mean, scale

        return CodePrior(*part("z_cut", z_cut), *part("z_style", z_style))

    def select(self, b: int) -> CodePrior:
        """The prior of start ``b`` alone (a race's winner)."""
        pick = lambda m: m if m is None or m.dim() == 1 else m[b:b + 1]
        return CodePrior(pick(self.cut_mean), self.cut_scale, pick(self.style_mean),
                         self.style_scale)

    def penalty(self, z_cut: torch.Tensor | None, z_style: torch.Tensor) -> torch.Tensor:
        """(B,) for codes z_cut (B, n_z_cut) or None, z_style (B, n_z_style)."""
        out = (((z_style - self.style_mean) * self.style_scale) ** 2).sum(1)
        if z_cut is not None:
            out = out + (((z_cut - self.cut_mean) * self.cut_scale) ** 2).sum(1)
        return out


def offset_points(problem: FitProblem, delta: torch.Tensor, index: torch.Tensor | None = None,
             ) -> torch.Tensor:
    """The shifted points of B offsets delta (B, 3): (B, N, 3), or (B, R, 3) of the points
    ``index`` (B, R). Mirrored points move by the mirror image of delta."""
    flip = torch.tensor([-1.0, 1.0, 1.0])
    points = problem.canon_points if index is None else problem.canon_points[index]
    mirrored = problem.mirrored if index is None else problem.mirrored[index]
    if index is None:
        points, mirrored = points[None], mirrored[None]
    d = delta[:, None, :]
    return points - torch.where(mirrored[..., None], d * flip, d)


def fit_loss(u: torch.Tensor, problem: FitProblem, cfg: FitConfig) -> torch.Tensor:
    """Data term for B candidate codes of one garment: u (B, N) network units -> (B,).

    ``paper``: Eq. 2 as written: mean over garment pixels of min |C| over the pixel's points,
    plus the mean |C - d_max| over the points of negative pixels.
    ``silhouette`` (default): the same per-ray minima, hinged at the level that is meshed and
    rendered: a garment ray pays ``relu(min |C| - 0.7 iso)``, a negative ray pays
    ``relu(1.3 iso - min |C|)``. A pixel is covered exactly when its ray's minimum is below the
    iso level, so this is the silhouette that the re-rendering check measures; with a learned
    field whose floor on the surface is ~2 mm, Eq. 2's |C| term instead rewards fattening the
    field everywhere (measured: the true code scored worse than a wrong, longer garment).
    """
    n_rays = int(problem.pixel.max()) + 1
    mins = ray_minima(u.abs(), problem.pixel, n_rays)
    ray_pos = ray_is_positive(problem, n_rays)
    seen = torch.isfinite(mins[0])  # rays with a point; the same for every code
    if cfg.objective != "paper":
        return ray_hinges(mins[:, seen], ray_pos[seen], problem, cfg)
    terms = u.new_zeros(u.shape[0])
    if (seen & ray_pos).any():
        terms = terms + mins[:, seen & ray_pos].mean(1)
    neg = ~problem.is_positive
    if neg.any():
        terms = terms + cfg.negative_weight * (u[:, neg] - UDF_CUTOFF).abs().mean(1)
    return terms


def ray_minima(u_abs: torch.Tensor, pixel: torch.Tensor, n_rays: int) -> torch.Tensor:
    """Per-ray minima (B, n_rays) of |C| (B, N) over the points of each ray (pixel (N,));
    inf for a ray without points."""
    B = u_abs.shape[0]
    return torch.full((B, n_rays), float("inf")).scatter_reduce(
        1, pixel.expand(B, -1), u_abs, reduce="amin", include_self=True)


def ray_is_positive(problem: FitProblem, n_rays: int) -> torch.Tensor:
    ray_pos = torch.zeros(n_rays, dtype=torch.bool)
    ray_pos[problem.pixel[problem.is_positive]] = True
    return ray_pos


def ray_hinges(mins: torch.Tensor, ray_pos: torch.Tensor, problem: FitProblem,
               cfg: FitConfig) -> torch.Tensor:
    """The silhouette objective (see ``fit_loss``) from per-ray minima: mins (B, R) of |C|,
    ray_pos (R,) bool -> (B,)."""
    iso = problem.iso_mm / 1000 * UDF_UNITS_PER_METRE
    terms = mins.new_zeros(mins.shape[0])
    if ray_pos.any():
        terms = terms + torch.relu(mins[:, ray_pos] - 0.7 * iso).mean(1)
    if (~ray_pos).any():
        terms = terms + cfg.negative_weight * torch.relu(1.3 * iso - mins[:, ~ray_pos]).mean(1)
    return terms


def nearest_points(net, problem: FitProblem, z_cut, z_style, cfg: FitConfig,
                   delta: torch.Tensor | None = None,
                   candidates: torch.Tensor | None = None) -> torch.Tensor:
    """Each ray's nearest point to the garment's surface (smallest |C|) for B codes, forward
    only, in ``cfg.nearest_dtype``: (B, R) indices into the problem's points.

    candidates: (M,) point indices looked at (``ray_window``); None looks at every point. A ray
    none of whose points is a candidate gets N (the number of points)."""
    B, N = z_style.shape[0], len(problem.pixel)
    n_rays = int(problem.pixel.max()) + 1
    with torch.no_grad():
        index = torch.arange(N) if candidates is None else candidates
        if delta is None:
            features = problem.features if candidates is None else problem.features[index]
        else:
            features = point_branch_features(problem.point_mlp,
                                             offset_points(problem, delta, index.expand(B, -1)))
        dtype = resolve_dtype(cfg.nearest_dtype)
        u = decoder_trunk(net, problem.cluster_verts, z_cut, z_style, features.to(dtype),
                          compute_dtype=dtype).abs()
        pixel = problem.pixel[index].expand(B, -1)
        mins = ray_minima(u, pixel[0], n_rays)
        point = torch.where(u == mins.gather(1, pixel), index.expand(B, -1), N)
        return torch.full((B, n_rays), N).scatter_reduce(1, pixel, point, reduce="amin",
                                                         include_self=True)


def ray_window(problem: FitProblem, nearest: torch.Tensor, width: int) -> torch.Tensor:
    """(M,) indices of the points at most ``width`` samples along their ray from the ray's
    nearest point of any of the B codes, nearest (B, R). A ray's points are contiguous and
    in depth order (``build_problem``), so samples along it are indices apart."""
    ref = nearest[:, problem.pixel]  # (B, N) each point's ray's nearest point, per code
    gap = (torch.arange(len(problem.pixel)) - ref).abs().amin(0)
    return torch.nonzero(gap <= width).squeeze(1)


def data_term(net, problem: FitProblem, z_cut, z_style, cfg: FitConfig,
              delta: torch.Tensor | None = None,
              nearest: torch.Tensor | None = None) -> torch.Tensor:
    """``fit_loss`` of B codes (B,), with gradients to z (and to the offsets delta (B, 3), metres,
    when given). For the silhouette objective only each ray's nearest point carries a
    gradient (that of its minimum), so the nearest points are found without gradient
    (``nearest_points``, or given as ``nearest`` (B, R)) and only they are evaluated again with it:
    the same value and gradient in two thirds of the time (measured: 0.13 vs 0.19 s a step,
    3 codes, 9600 points). Without offsets the point branch is the one computed once
    (``problem.features``); with them it is run again on the shifted points."""
    if cfg.objective == "paper":
        features = (problem.features if delta is None
                    else point_branch_features(problem.point_mlp, offset_points(problem, delta)))
        u = decoder_trunk(net, problem.cluster_verts, z_cut, z_style, features)
        return fit_loss(u, problem, cfg)
    n_rays = int(problem.pixel.max()) + 1
    if nearest is None:
        nearest = nearest_points(net, problem, z_cut, z_style, cfg, delta)
    seen = nearest[0] < len(problem.pixel)  # rays with a point
    index = nearest[:, seen]
    near_features = (problem.features[index] if delta is None else
                     point_branch_features(problem.point_mlp, offset_points(problem, delta, index)))
    u_near = decoder_trunk(net, problem.cluster_verts, z_cut, z_style, near_features)
    return ray_hinges(u_near.abs(), ray_is_positive(problem, n_rays)[seen], problem, cfg)

