"""``fit_person``: every garment of one person fitted at once, one Adam loop over their codes."""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass

import numpy as np
import torch

from smplicit.body import BodyOutput
from smplicit.core.model import GarmentCode, SMPLicit
from smplicit.fitting.config import FitConfig
from smplicit.fitting.objective import CodePrior, data_term, nearest_points, ray_window
from smplicit.fitting.problem import BodyDepth, FitProblem, GarmentTarget, build_problem
from smplicit.fitting.starts import (
    best_starts,
    problem_subset,
    regressed_starts,
    stack_codes,
    start_candidates,
)
from smplicit.geometry.camera import Camera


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
    offset: list[float] | None = None
    """Canonical-frame translation (3,) metres the garment is meshed at (``offset_max``);
    None: none (not fitted, or not kept: ``offset_keep_ratio``)."""
    paired_loss: float | None = None
    """With ``offset_max``: the final data term of the other fit of the pair (the one with
    the offset when ``offset`` is None, the one without it otherwise)."""


@dataclass
class _GarmentState:
    """One fit of a garment during the loop: its codes (B starts while racing, then 1), its
    Adam and its loss curve."""

    problem: FitProblem
    net: torch.nn.Module
    z_cut: torch.Tensor | None  # (B, n_z_cut)
    z_style: torch.Tensor  # (B, n_z_style)
    names: list[str]  # (B,) where each start came from
    init_loss: float
    race: FitProblem  # the rays the starts race on (the problem itself without a race)
    cfg: FitConfig  # the fitting parameters of its class (``FitConfig.for_class``)
    prior: CodePrior  # what lambda_z pulls the codes towards (``FitConfig.prior``)
    theta: torch.Tensor | None = None  # (B, 3) offsets, delta = offset_max * tanh(theta)
    nearest: torch.Tensor | None = None  # (B, R) each ray's nearest point, the last step's
    stopped: bool = False  # its loss settled (``FitConfig.stop_patience``): no more steps
    curve: list[float] = dataclasses.field(default_factory=list)  # best data term per step
    last: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(1))  # (B,) latest
    opt: torch.optim.Adam = dataclasses.field(init=False)  # over this fit's leaves

    def __post_init__(self) -> None:
        self.opt = self.optimizer()

    def optimizer(self) -> torch.optim.Adam:
        """Adam over the codes (``lr``) and the offsets (``offset_lr``); each group's
        ``initial_lr`` is what the decay starts from."""
        groups = [{"params": [t for t in (self.z_cut, self.z_style) if t is not None],
                   "lr": self.cfg.lr, "initial_lr": self.cfg.lr}]
        if self.theta is not None:
            groups.append({"params": [self.theta], "lr": self.cfg.offset_lr,
                           "initial_lr": self.cfg.offset_lr})
        return torch.optim.Adam(groups)

    def delta(self) -> torch.Tensor | None:
        """(B, 3) metres, or None without offsets: across the camera's axis only (depth is
        not seen; ``canonical_depth_axis``)."""
        if self.theta is None:
            return None
        delta = self.cfg.offset_max * torch.tanh(self.theta)
        axis = self.problem.depth_axis
        return delta - (delta @ axis)[:, None] * axis

    def twin(self) -> _GarmentState:
        """This garment's fit with the offset: the same codes as fresh leaves, theta 0, its
        own Adam, a copy of the curve so far."""
        z_cut, z_style = (None if self.z_cut is None
                          else self.z_cut.detach().clone().requires_grad_(True),
                          self.z_style.detach().clone().requires_grad_(True))
        return dataclasses.replace(
            self, z_cut=z_cut, z_style=z_style, names=list(self.names),
            theta=torch.zeros(z_style.shape[0], 3, requires_grad=True), stopped=False,
            curve=list(self.curve))

    def keep(self, b: int) -> None:
        """End the race: go on from start ``b`` alone, with a fresh Adam (only the optimiser
        of the garment that raced restarts)."""
        self.z_cut = (None if self.z_cut is None
                      else self.z_cut[b:b + 1].detach().requires_grad_(True))
        self.z_style = self.z_style[b:b + 1].detach().requires_grad_(True)
        if self.theta is not None:
            self.theta = self.theta[b:b + 1].detach().requires_grad_(True)
        self.names = self.names[b:b + 1]
        self.prior = self.prior.select(b)
        self.last = self.last[b:b + 1]
        self.nearest = None  # they were the race's rays
        self.opt = self.optimizer()

    def goes_on(self, it: int) -> bool:
        """Whether this fit takes a step at iteration ``it``; marks it stopped once its loss
        has settled (``FitConfig.stop_patience``)."""
        c = self.cfg
        if it >= c.iterations or self.stopped:  # this garment is done; the others go on
            return False
        if c.stop_patience and has_settled(self.curve[c.race_iterations:], c.stop_patience,
                                           c.stop_tolerance):
            self.stopped = True
            return False
        return True

    def step(self, it: int, total: torch.Tensor | float) -> torch.Tensor:
        """Iteration ``it``'s loss of this fit added to ``total`` (scalar), after setting its
        learning rates and nearest points; records its data term."""
        c = self.cfg
        decay = (c.final_lr / c.lr) ** (1.0 / max(c.iterations - 1, 1))
        for group in self.opt.param_groups:
            group["lr"] = group["initial_lr"] * decay**it
        on = self.race if self.z_style.shape[0] > 1 else self.problem
        if c.objective != "paper":  # only the silhouette objective has nearest points
            refresh = c.race_refresh if it < c.race_iterations else c.nearest_refresh
            full = (self.nearest is None or c.nearest_window == 0 or it % refresh == 0
                    or it == c.race_iterations)
            self.nearest = nearest_points(self.net, on, self.z_cut, self.z_style, c, self.delta(),
                                          None if full else ray_window(on, self.nearest,
                                                                       c.nearest_window))
        data = data_term(self.net, on, self.z_cut, self.z_style, c, self.delta(),
                         nearest=self.nearest)  # (B,) per start
        total = total + (data + c.lambda_z * self.prior.penalty(self.z_cut, self.z_style)).sum()
        if self.theta is not None:
            total = total + c.offset_prior * (self.theta**2).sum()
        self.last = data.detach().numpy()
        self.curve.append(float(data.detach().min()))
        return total

    def final_loss(self) -> float:
        """The last data term (the initial one without a step)."""
        return self.curve[-1] if self.curve else self.init_loss


def has_settled(curve: list[float], patience: int, tolerance: float) -> bool:
    """Whether the last ``patience`` values of a loss curve improved on the best of the (at
    least five) values before them by less than ``tolerance`` (relative)."""
    if len(curve) < patience + 5:
        return False
    before = min(curve[:-patience])
    return min(curve[-patience:]) > (1.0 - tolerance) * before


@dataclass
class _Garment:
    """One garment of the person being fitted: its target and rays, its starting codes, its
    fits (the one without the offset first, then its twin with it) and the one kept."""

    target: GarmentTarget
    cfg: FitConfig  # its class's (``FitConfig.for_class``)
    key: int  # crc32 of its class: its streams do not depend on the person's other garments
    problem: FitProblem | None  # None: no pixel, or no ray point left (not fitted)
    candidates: list[GarmentCode] = dataclasses.field(default_factory=list)
    starts: list[int] = dataclasses.field(default_factory=list)  # into candidates, best first
    runs: list[_GarmentState] = dataclasses.field(default_factory=list)
    kept: _GarmentState | None = None
    result: GarmentFit | None = None

    def start(self, model: SMPLicit, shape: torch.Tensor, posed: BodyOutput, camera: Camera,
              seed: int) -> None:
        """Rank its starting codes (streams seeded by ``seed``) and begin its fits: the best
        starts (several race), and the twin with the offset now when there is no race."""
        c, problem = self.cfg, self.problem
        net = model.cluster(self.target.cluster).decoder
        for p in net.parameters():
            p.requires_grad_(False)
        self.candidates, searched = start_candidates(
            model, self.target, c, seed=seed,
            regressed=regressed_starts(model, shape, posed, camera, self.target, c))
        # A search ranks its codes, and the best race, on one share of the rays: the race
        # only has to tell starts apart.
        ranking = problem_subset(problem, c.search_ray_fraction, seed=seed) if searched else None
        self.starts, init_loss = best_starts(net, problem, ranking, self.candidates, c,
                                             seed=seed + 1)
        codes = [self.candidates[i] for i in self.starts]
        z_cut, z_style = stack_codes(codes)
        prior = CodePrior.of(model.cluster(self.target.cluster).latents, z_cut, z_style,
                             c.prior)
        self.runs = [_GarmentState(problem, net, z_cut, z_style, [k.name for k in codes],
                                   init_loss, problem if len(codes) == 1 else ranking, c, prior)]
        if c.offset_max > 0 and len(codes) == 1:  # no race: the twin starts now
            self.runs.append(self.runs[0].twin())

    def finish(self) -> GarmentFit:
        """Keep the fit without the offset unless its twin's final data term is below
        ``offset_keep_ratio`` of it; its result."""
        finals = [s.final_loss() for s in self.runs]
        k = 0  # the one without the offset comes first
        for j in range(1, len(self.runs)):
            if finals[j] < self.runs[j].cfg.offset_keep_ratio * finals[k]:
                k = j
        s = self.kept = self.runs[k]
        b = int(np.argmin(s.last)) if s.cfg.iterations else 0  # a race that never ended
        paired = [f for j, f in enumerate(finals) if j != k]
        self.result = GarmentFit(
            garment_class=self.target.garment_class, cluster=self.target.cluster,
            z_cut=None if s.z_cut is None else s.z_cut[b].detach().tolist(),
            z_style=s.z_style[b].detach().tolist(),
            loss=finals[k], initial_loss=s.init_loss,
            init=s.names[b], iterations=len(s.curve), num_points=len(s.problem.pixel),
            num_positive_pixels=int(self.target.positive.sum()),
            offset=None if s.theta is None else s.delta()[b].detach().tolist(),
            paired_loss=paired[0] if paired else None,
        )
        return self.result


def _run_adam(garments: list[_Garment]) -> None:
    """Step every fit of the garments in one loop until each has done its class's
    ``iterations`` or settled. One Adam per fit (Adam is per element, so this equals one over
    all codes): ending a race restarts only the optimiser of the garment that raced."""
    runs = [(g, s) for g in garments for s in g.runs]
    for it in range(max((s.cfg.iterations for _, s in runs), default=0)):
        total, active = 0.0, []
        for g, s in runs:  # grows as races end: a twin takes its first step this iteration
            if not s.goes_on(it):
                continue
            if it == s.cfg.race_iterations and s.z_style.shape[0] > 1:  # its race is over
                s.keep(int(np.argmin(s.last)) if it else 0)
                if s.cfg.offset_max > 0:  # the twin with the offset goes on from the winner
                    g.runs.append(s.twin())
                    runs.append((g, g.runs[-1]))
            total = s.step(it, total)
            active.append(s.opt)
        if not active:  # every garment has stopped
            break
        for opt in active:
            opt.zero_grad(set_to_none=True)
        total.backward()
        for opt in active:
            opt.step()


def fit_person(model: SMPLicit, shape: torch.Tensor, posed: BodyOutput,
               targets: list[GarmentTarget], camera: Camera, depth: np.ndarray,
               body_visible: np.ndarray, cfg: FitConfig = FitConfig(),  # noqa: B008 (frozen)
               ) -> tuple[list[GarmentFit], dict]:
    """Fit every garment of one person at once (one Adam over all their codes).

    Args:
        shape (1, S), posed: the person's body; targets: one per garment class to fit;
        camera; depth (H, W) camera-z of the nearest body surface per pixel (inf where none);
        body_visible (H, W) bool pixels where this person's body is the nearest surface.
    Returns:
        the fits, and debug data (loss curves, projected points per garment).
    """
    bodies = BodyDepth(depth, body_visible)
    garments = []
    for t in targets:
        c = cfg.for_class(t.garment_class)
        # Each class's rays, searched codes and race rays from streams of its own: the other
        # garments of the person, their order and their per_class values do not move them.
        key = zlib.crc32(t.garment_class.encode())
        problem = build_problem(model, shape, posed, t, camera, bodies, c,
                                np.random.default_rng([cfg.seed, key]))
        garments.append(_Garment(t, c, key, problem))
    fitted = [g for g in garments if g.problem is not None]
    for g in fitted:
        g.start(model, shape, posed, camera, seed=cfg.seed * 2**32 + g.key)
    _run_adam(fitted)
    for g in fitted:
        for s in g.runs:
            for p in s.net.parameters():
                p.requires_grad_(True)
    fits = [g.finish() for g in fitted]
    debug = {"curves": {g.target.garment_class: g.kept.curve for g in fitted},
             "points": {g.target.garment_class: (g.problem.uv, g.problem.is_positive.numpy())
                        for g in fitted}}
    return fits, debug
