"""Fitting garment codes to a segmented image: the paper's Eq. 2, vectorised.

For one person and one garment: rays are cast through pixels of the garment and through
negative pixels near the person; points are sampled along each ray in a depth band around the
person's body, points hidden by a body are dropped (depth test), and the rest are pulled back
to the cluster's canonical pose (``unskin_points``). A ray's points are its pixel's points.
Eq. 2 (``objective: paper``): a pixel of the garment's class contributes the minimum over its
points of |C|; a pixel of background or of another class contributes |C - d_max| for its
points; pixels of other people and of classes that may lie over the garment (a coat over a
T-shirt) contribute nothing; plus lambda |z|^2. The default ``silhouette`` objective hinges the
same per-ray minima at the level that is meshed (see ``_loss`` for why).

Starts: Adam from a single start only refines the cut it starts from (from a T-shirt it
never reaches a crop top: the hinges give no gradient towards a cut far away), so each
garment first ranks the mean, the prototypes and ``search_codes`` draws from the latent
statistics on a share of its rays, the best ``race_starts`` run Adam side by side for
``race_iterations``, and the best of those goes on alone. With ``start: regress`` the hundred
draws give way to one code read off the garment's mask by the cluster's start regressor
(``smplicit.start_regressor``) and a few drawn around it, ranked and raced with the mean and
the prototypes.

The canonical points never move while z changes, so everything of the decoder that does not
depend on z (fc0_query, fc1_query and fc0's point columns) is computed once per garment; each
iteration runs only fc0's bias, fc1..fc4 over the points, without gradient, and once more
with gradient at each ray's nearest point (the only one a minimum's gradient reaches).
Per-pixel minima are one ``scatter_reduce`` (no loop over pixels).

Offsets (``offset_max``, by default for hair and upper garments): the garment may also move
in its canonical frame, across the camera's axis, to make up for the body estimate's error;
its point branch then runs again each step on the moved points. Such a garment is fitted
twice, without and with the offset (a twin from the race's winner, or from the start without
a race), and the offset is kept only where it lowers the final data term enough
(``offset_keep_ratio``).

Shoes: the model describes the left shoe; points of the right foot (x < 0 in the canonical
frame) are evaluated at their mirror image, which is how the right shoe is meshed too.
"""

from __future__ import annotations

import dataclasses
import weakref
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from smplicit.body import BodyOutput
from smplicit.camera import Camera
from smplicit.formats.label_maps import GARMENT_CLASSES
from smplicit.model import GarmentCode, SMPLicit
from smplicit.network import UDF_CUTOFF, UDF_UNITS_PER_METRE
from smplicit.precision import check_dtype_name, resolve_dtype, resolved_name
from smplicit.udf_eval import FoldedDecoder, _flush_denormals

# How far from the canonical body a garment's surface can be, metres (skirts flare, hair hangs).
REACH = {"upper": 0.12, "pants": 0.12, "skirt": 0.35, "hair": 0.25, "shoes": 0.06}


@dataclass(frozen=True)
class FitConfig:
    """Fitting of the garment codes of one person (paper Eq. 2)."""

    iterations: int = 50
    """Adam iterations, at most (``stop_patience``)."""
    stop_patience: int = 8
    """A garment stops once its data term has improved on its best by less than
    ``stop_tolerance`` over this many iterations after its race (``_settled``; 0: always
    ``iterations``). Its learning rate follows the schedule of ``iterations`` all the same.
    Measured on the development sets: 32 iterations of 50 on average, ending 1.3 % above
    the full schedule's data term (``docs/experiments.md``)."""
    stop_tolerance: float = 0.01
    """Relative improvement that counts, for ``stop_patience``."""
    lr: float = 0.05
    """Initial learning rate of z."""
    final_lr: float = 3e-4
    """Learning rate reached at the last iteration (exponential decay)."""
    lambda_z: float = 1e-3
    """Weight of |z|^2."""
    negative_weight: float = 1.0
    """Weight of the background / other-class term."""
    objective: str = "silhouette"
    """``silhouette`` (per-ray minima hinged at the meshed iso level) or ``paper`` (Eq. 2 as
    written: min |C| on garment pixels, |C - d_max| elsewhere); see ``_loss``."""
    mesh_resolution: int = 128
    """Meshing grid of the garments (keep equal to mesh_layers.resolution): the silhouette
    objective's threshold is the level meshed on that grid (``SMPLicit.mesh_iso_mm``)."""
    positive_rays: int = 350
    """Rays through pixels of the garment (a random subset when there are more)."""
    negative_rays: int = 250
    """Rays through negative pixels near the person."""
    samples_per_ray: int = 16
    """Stratified points per ray."""
    boundary_band_px: int = 10
    """``band_fraction`` of the negative rays come from pixels within this distance of the
    garment."""
    band_fraction: float = 0.5
    """Share of the negative rays in the band around the garment's outline."""
    person_fraction: float = 0.0
    """Share of the negative rays through the person's own pixels of other classes
    (``GarmentTarget.person_negative``: the skin below a short sleeve, the T-shirt between
    the sides of an open jacket): where the garment is surely absent yet a wrong code puts
    it. The rest of the negative rays go anywhere near the person."""
    depth_margin: float = 0.005
    """A point counts as hidden when it is this far (metres) behind a body's surface."""
    min_pixels: int = 30
    """Garments with fewer pixels of their class on the person are not fitted."""
    init_from_prototypes: bool = True
    """Score the cluster's prototypes as starting codes too; a coat always starts from the
    open jacket."""
    coat_sleeve_starts: tuple[float, ...] = (-3.0, -1.5, 1.5, 3.0)
    """A coat starts from the open jacket and from it moved along the first z_cut direction
    (the sleeve length) by these many standard deviations; the starts race as the searched
    ones do. () keeps the open jacket alone. From the long-sleeved jacket alone, Adam kept
    the sleeves on a sleeveless open shirt."""
    start: str = "regress"
    """How the starts of ``search_clusters`` are found: ``regress`` reads one code off the
    garment's mask with the cluster's start regressor (``smplicit.start_regressor``, trained
    by ``smplicit.train_start``) and ranks it, ``regress_draws`` codes around it, the mean
    and the prototypes; ``search`` ranks ``search_codes`` codes drawn from the latent
    statistics instead (the brute force: about as accurate, 1.7x slower on the demo; with
    ``screen_keep: 16`` and ``race_starts: 4`` as it was tuned; skirts by default,
    ``per_class``). A cluster without a regressor for its weights (official checkpoints) is
    searched."""
    regress_draws: int = 16
    """With ``start: regress``: codes drawn around the regressed one (``regress_spread``
    latent standard deviations), ranked with it: one prediction misses where several cuts
    fit the mask alike (skirts on noisy bodies)."""
    regress_spread: float = 0.5
    """Spread of those draws, in latent standard deviations."""
    search_codes: int = 128
    """Codes drawn from the cluster's latent statistics, ranked with the mean and the
    prototypes as starting codes (clusters in ``search_clusters``; not for coats, nor for
    weights without statistics). Adam from one start only refines: from a T-shirt it never
    finds a crop top, and the per-ray hinges give no gradient towards a cut far away."""
    search_clusters: tuple[str, ...] = ("upper", "pants", "skirt")
    """Clusters whose starts are searched. Not hair: from the front its length behind the
    back is hidden, and a search picks any length that matches the front (worse in 3D); nor
    shoes (no z_cut, and they fit well from the mean)."""
    search_ray_fraction: float = 0.6
    """Share of each garment's rays the search screens its codes on (forward only), and the
    race runs on: more rays rank starts better (fewer wrong cuts picked) at more time."""
    search_dtype: str = "auto"
    """Precision of that screening: ``auto`` (bfloat16 where this CPU runs it faster,
    ``smplicit.precision``), ``float32`` or ``bfloat16``; the race and the fit stay float32.
    The screening only has to order codes: bfloat16 picked the same starts as float32 on the
    development sets (``docs/experiments.md``)."""
    nearest_dtype: str = "auto"
    """Precision of each step's forward pass over all the points, which only picks every
    ray's nearest point (``auto``, ``float32`` or ``bfloat16``); the loss and its gradient at
    those points stay float32 (``objective: silhouette``)."""
    screen_ray_fraction: float = 0.15
    """Share of each garment's rays on which all the searched codes are screened first; only
    the ``screen_keep`` best are then ranked on ``search_ray_fraction`` of the rays. 0 (or not
    below ``search_ray_fraction``) ranks every code on that share directly."""
    screen_keep: int = 6
    """Codes the first screening keeps for the ranking."""
    nearest_window: int = 2
    """Between full passes, each ray's nearest point is looked for only among the samples
    this many places either side of the one found last (0: every step is a full pass). The
    gradient is the same wherever the nearest point stays inside the window."""
    nearest_refresh: int = 10
    """A full nearest-point pass every this many iterations after the race."""
    race_refresh: int = 3
    """The same in the first ``race_iterations`` iterations (the race, where there is one),
    while the codes still move far (1: every iteration)."""
    race_starts: int = 2
    """The best-ranked starts run Adam side by side (one batch, on the rays they were ranked
    on); a start's initial score predicts its final loss badly, so a short race decides."""
    race_iterations: int = 10
    """Iterations of the race; then each garment goes on from its best start alone."""
    offset_max: float = 0.0
    """Metres a garment may move in its canonical frame, to make up for the body estimate's
    error: ``delta = offset_max * tanh(theta)`` per axis, less its part along the camera's
    axis (depth, which one image does not see; ``_canonical_depth_axis``); theta is fitted
    with z, and mesh_layers moves the canonical mesh by delta. The garment is fitted without
    it and with it (a twin of the race's winner), and the offset kept only where it lowers
    the final data term enough (``offset_keep_ratio``). 0 keeps the garment where the body
    puts it. The paper fits z alone on a body it trusts; a head a few pixels low leaves the
    hair no code that covers the top of the head and clears the forehead."""
    offset_keep_ratio: float = 1.0
    """The fit with the offset is kept only when its final data term is below this share of
    the one without."""
    offset_lr: float = 0.2
    """Initial learning rate of theta (decayed as z's is)."""
    offset_prior: float = 1e-3
    """Weight of |theta|^2 (theta = atanh(delta / offset_max)): a mild pull towards 0."""
    seed: int = 0
    """Seed of the sample points."""
    per_class: dict[str, dict[str, Any]] = dataclasses.field(
        default_factory=lambda: {
            "hair": {"negative_weight": 2.0, "offset_max": 0.05, "offset_keep_ratio": 0.62},
            "upper": {"offset_max": 0.03},
            "skirt": {"start": "search", "screen_keep": 16, "race_starts": 4}})
    """Per garment class (upper, coat, pants, skirt, hair, shoes), values that replace the
    fields above for the garments of that class, e.g. ``{"hair": {"positive_rays": 500}}``
    (``for_class``). Every garment of a person still runs in the same Adam loop: a class
    with more ``iterations`` goes on alone once the others have stopped. Giving it replaces
    the whole mapping (keep hair's entry). Hair weighs its negative pixels double: its
    positive ones are few (100-500 pixels a head) and the fitted hair spread past them, beside
    the face.

    Skirts are searched (the brute force as it was tuned): their start regressor is the
    weakest (``python benchmarks/bench_start_regressor.py --cluster skirt``).

    Offsets: hair may move up to 5 cm (a head a few pixels off leaves the hair no code that
    fits), kept only where they lower the final data term clearly (below 0.62 of the fit
    without): on exact bodies an offset trims the model's misfit, not the body's error.
    Upper garments may move 3 cm, kept where lower at all. Coats are not offset by default:
    their twin fit costs more time than it gains. The measurements behind these choices are
    in ``docs/experiments.md``."""

    def __post_init__(self) -> None:
        for name in ("search_dtype", "nearest_dtype"):
            check_dtype_name(getattr(self, name), name)
        if self.start not in ("search", "regress"):
            raise ValueError(f"start must be 'search' or 'regress', got {self.start!r}")
        if self.nearest_window < 0 or self.nearest_refresh < 1 or self.race_refresh < 1:
            raise ValueError(f"nearest_window must be >= 0, nearest_refresh and race_refresh "
                             f">= 1; got {self.nearest_window}, {self.nearest_refresh}, "
                             f"{self.race_refresh}")
        # Not per class: one seed per person; the level the objective hinges at must be the
        # one mesh_layers meshes.
        fields = {f.name for f in dataclasses.fields(self)} - {"per_class", "seed",
                                                               "mesh_resolution"}
        for name, overrides in self.per_class.items():
            if name not in GARMENT_CLASSES:
                raise ValueError(f"per_class: unknown garment class {name!r}; expected one of "
                                 f"{', '.join(GARMENT_CLASSES)}")
            unknown = sorted(set(overrides) - fields)
            if unknown:
                raise ValueError(f"per_class.{name}: {', '.join(unknown)} cannot be set per "
                                 f"class; allowed: {', '.join(sorted(fields))}")
            self.for_class(name)  # each class's own values are checked too

    def cache_content(self) -> dict[str, str]:
        """What ``auto`` precisions mean on this machine, for the pipeline's cache keys."""
        return {name: resolved_name(getattr(self, name))
                for name in ("search_dtype", "nearest_dtype")}

    def for_class(self, garment_class: str) -> FitConfig:
        """The configuration garments of ``garment_class`` are fitted with."""
        overrides = self.per_class.get(garment_class)
        if not overrides:
            return self
        as_float = lambda k, v: (float(v) if isinstance(getattr(self, k), float)
                                 and isinstance(v, int) and not isinstance(v, bool) else v)
        return dataclasses.replace(self, per_class={},
                                   **{k: as_float(k, v) for k, v in overrides.items()})


@dataclass
class GarmentTarget:
    """What the image says about one garment of one person.

    positive, negative: (H, W) bool; pixels in neither are unknown. person_negative
    (H, W) bool or None: the negative pixels that belong to the person (other classes, skin),
    sampled apart with ``FitConfig.person_fraction``.
    """

    garment_class: str
    cluster: str
    positive: np.ndarray
    negative: np.ndarray
    person_negative: np.ndarray | None = None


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
class _Problem:
    target: GarmentTarget
    canon_points: torch.Tensor  # (N, 3)
    pixel: torch.Tensor  # (N,) int64 flat pixel index
    is_positive: torch.Tensor  # (N,) bool
    features: torch.Tensor  # (N, 312) z-independent part of fc0
    cluster_verts: torch.Tensor  # (1, K, 3)
    uv: np.ndarray  # (N, 2) for debug pictures
    iso_mm: float  # the level this garment is meshed at
    point_mlp: tuple[torch.Tensor, ...]  # the point branch (``_point_mlp``)
    mirrored: torch.Tensor  # (N,) bool: points read at their mirror image (the right shoe)
    depth_axis: torch.Tensor  # (3,) the camera's axis in the canonical frame: offsets avoid it


def _point_mlp(net, cluster_verts: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """The z-independent point branch up to fc0's point columns: (W0 (3, 128), b0 (128,),
    W1, b1, W2 (256, 312)). Any z gives the same branch."""
    dec = net.cfg
    z_style = torch.zeros(1, dec.n_z_style)
    z_cut = torch.zeros(1, dec.n_z_cut) if dec.n_z_cut else None
    with torch.no_grad():
        f = FoldedDecoder.from_network(net, cluster_verts, z_cut, z_style)
        return (f.weights_t[0], f.biases[0][0], f.weights_t[1], f.biases[1][0], f.weights_t[2])


def _point_features(mlp: tuple[torch.Tensor, ...], points: torch.Tensor) -> torch.Tensor:
    """fc0's input from the points (..., N, 3) -> (..., N, 312), without fc0's z-dependent
    bias; gradients flow to the points when they carry them."""
    w0, b0, w1, b1, w2 = mlp
    h = torch.relu(points @ w0 + b0)
    return torch.relu(h @ w1 + b1) @ w2


def _offsets(problem: _Problem, delta: torch.Tensor, index: torch.Tensor | None = None,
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


def _trunk(net, cluster_verts, z_cut, z_style, features: torch.Tensor,
           compute_dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """UDF (B, N) float32 in network units from precomputed point features, (N, 312) shared
    by the B codes or (B, N, 312) one set per code; grads to z in float32. ``compute_dtype``
    bfloat16 (forward only) runs the trunk in bfloat16 on features given in bfloat16.

    The same numbers as ``FoldedDecoder.from_network`` folds, but only the part that depends
    on z is folded per call: fc0's bias from z; fc1..fc4 come from ``_trunk_constants``.
    """
    if any(p.requires_grad for p in net.parameters()):  # training: fold it all, with grads
        f = FoldedDecoder.from_network(net, cluster_verts.expand(z_style.shape[0], -1, -1),
                                       z_cut, z_style, compute_dtype=compute_dtype)
        fc0_bias, layers, out_w, out_b = f.biases[2], zip(f.weights_t[3:], f.biases[3:]), \
            f.out_weight, f.out_bias
    else:
        const = _trunk_constants(net, compute_dtype)
        z_cut = net.check_codes(z_cut, z_style)
        n_style, n_point = net.fc0_cloth.out_features, net.fc1_query.out_features
        w_fc0 = const["fc0"]
        fc0_bias = (net.fc0.bias + net.style_features(z_style) @ w_fc0[:, :n_style].T
                    + z_cut @ w_fc0[:, n_style + n_point:].T).to(compute_dtype)
        layers, out_w, out_b = const["layers"], const["out_weight"], const["out_bias"]
    h = torch.relu((features if features.dim() == 3 else features[None])
                   + fc0_bias[:, None, :])
    for w_t, b in layers:
        h = torch.relu(h @ w_t + b[:, None, :])
    return (h @ out_w + out_b).float()


_TRUNK_CONSTANTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _trunk_constants(net, compute_dtype: torch.dtype) -> dict[str, Any]:
    """A frozen network's z-independent constants as ``FoldedDecoder.from_network`` makes
    them: fc0's weight, fc1..fc3 ((in, out) weights, (1, out) biases) and fc4, in
    ``compute_dtype`` after fc0. Cached per network and dtype until a parameter changes."""
    versions = tuple(p._version for p in net.parameters())
    cached = _TRUNK_CONSTANTS.setdefault(net, {}).get(compute_dtype)
    if cached is not None and cached[0] == versions:
        return cached[1]
    with torch.no_grad():
        trunk = [(layer.weight()[:, :, 0], layer.bias) for layer in net.trunk_layers()]
        *hidden, (fc4_w, fc4_b) = trunk
        const = {
            "fc0": net.fc0.weight()[:, :, 0],
            "layers": tuple((_flush_denormals(w.T.contiguous().to(compute_dtype)),
                             b[None].to(compute_dtype)) for w, b in hidden),
            "out_weight": _flush_denormals(fc4_w[0].to(compute_dtype)),
            "out_bias": fc4_b.to(compute_dtype),
        }
    _TRUNK_CONSTANTS[net][compute_dtype] = (versions, const)
    return const


def _loss(u: torch.Tensor, problem: _Problem, cfg: FitConfig) -> torch.Tensor:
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
    mins = _ray_minima(u.abs(), problem.pixel, n_rays)
    ray_pos = _ray_is_positive(problem, n_rays)
    seen = torch.isfinite(mins[0])  # rays with a point; the same for every code
    if cfg.objective != "paper":
        return _hinges(mins[:, seen], ray_pos[seen], problem, cfg)
    terms = u.new_zeros(u.shape[0])
    if (seen & ray_pos).any():
        terms = terms + mins[:, seen & ray_pos].mean(1)
    neg = ~problem.is_positive
    if neg.any():
        terms = terms + cfg.negative_weight * (u[:, neg] - UDF_CUTOFF).abs().mean(1)
    return terms


def _ray_minima(u_abs: torch.Tensor, pixel: torch.Tensor, n_rays: int) -> torch.Tensor:
    """Per-ray minima (B, n_rays) of |C| (B, N) over the points of each ray (pixel (N,));
    inf for a ray without points."""
    B = u_abs.shape[0]
    return torch.full((B, n_rays), float("inf")).scatter_reduce(
        1, pixel.expand(B, -1), u_abs, reduce="amin", include_self=True)


def _ray_is_positive(problem: _Problem, n_rays: int) -> torch.Tensor:
    ray_pos = torch.zeros(n_rays, dtype=torch.bool)
    ray_pos[problem.pixel[problem.is_positive]] = True
    return ray_pos


def _hinges(mins: torch.Tensor, ray_pos: torch.Tensor, problem: _Problem,
            cfg: FitConfig) -> torch.Tensor:
    """The silhouette objective (see ``_loss``) from per-ray minima: mins (B, R) of |C|,
    ray_pos (R,) bool -> (B,)."""
    iso = problem.iso_mm / 1000 * UDF_UNITS_PER_METRE
    terms = mins.new_zeros(mins.shape[0])
    if ray_pos.any():
        terms = terms + torch.relu(mins[:, ray_pos] - 0.7 * iso).mean(1)
    if (~ray_pos).any():
        terms = terms + cfg.negative_weight * torch.relu(1.3 * iso - mins[:, ~ray_pos]).mean(1)
    return terms


def _nearest(net, problem: _Problem, z_cut, z_style, cfg: FitConfig,
             delta: torch.Tensor | None = None,
             candidates: torch.Tensor | None = None) -> torch.Tensor:
    """Each ray's nearest point to the garment's surface (smallest |C|) for B codes, forward
    only, in ``cfg.nearest_dtype``: (B, R) indices into the problem's points.

    candidates: (M,) point indices looked at (``_window``); None looks at every point. A ray
    none of whose points is a candidate gets N (the number of points)."""
    B, N = z_style.shape[0], len(problem.pixel)
    n_rays = int(problem.pixel.max()) + 1
    with torch.no_grad():
        index = torch.arange(N) if candidates is None else candidates
        if delta is None:
            features = problem.features if candidates is None else problem.features[index]
        else:
            features = _point_features(problem.point_mlp,
                                       _offsets(problem, delta, index.expand(B, -1)))
        dtype = resolve_dtype(cfg.nearest_dtype)
        u = _trunk(net, problem.cluster_verts, z_cut, z_style, features.to(dtype),
                   compute_dtype=dtype).abs()
        pixel = problem.pixel[index].expand(B, -1)
        mins = _ray_minima(u, pixel[0], n_rays)
        point = torch.where(u == mins.gather(1, pixel), index.expand(B, -1), N)
        return torch.full((B, n_rays), N).scatter_reduce(1, pixel, point, reduce="amin",
                                                         include_self=True)


def _window(problem: _Problem, nearest: torch.Tensor, width: int) -> torch.Tensor:
    """(M,) indices of the points at most ``width`` samples along their ray from the ray's
    nearest point of any of the B codes, nearest (B, R). A ray's points are contiguous and
    in depth order (``build_problem``), so samples along it are indices apart."""
    ref = nearest[:, problem.pixel]  # (B, N) each point's ray's nearest point, per code
    gap = (torch.arange(len(problem.pixel)) - ref).abs().amin(0)
    return torch.nonzero(gap <= width).squeeze(1)


def _data_term(net, problem: _Problem, z_cut, z_style, cfg: FitConfig,
               delta: torch.Tensor | None = None,
               nearest: torch.Tensor | None = None) -> torch.Tensor:
    """``_loss`` of B codes (B,), with gradients to z (and to the offsets delta (B, 3), metres,
    when given). For the silhouette objective only each ray's nearest point carries a
    gradient (that of its minimum), so the nearest points are found without gradient
    (``_nearest``, or given as ``nearest`` (B, R)) and only they are evaluated again with it:
    the same value and gradient in two thirds of the time (measured: 0.13 vs 0.19 s a step,
    3 codes, 9600 points). Without offsets the point branch is the one computed once
    (``problem.features``); with them it is run again on the shifted points."""
    if cfg.objective == "paper":
        features = (problem.features if delta is None
                    else _point_features(problem.point_mlp, _offsets(problem, delta)))
        return _loss(_trunk(net, problem.cluster_verts, z_cut, z_style, features), problem, cfg)
    n_rays = int(problem.pixel.max()) + 1
    if nearest is None:
        nearest = _nearest(net, problem, z_cut, z_style, cfg, delta)
    seen = nearest[0] < len(problem.pixel)  # rays with a point
    index = nearest[:, seen]
    near_features = (problem.features[index] if delta is None else
                     _point_features(problem.point_mlp, _offsets(problem, delta, index)))
    u_near = _trunk(net, problem.cluster_verts, z_cut, z_style, near_features)
    return _hinges(u_near.abs(), _ray_is_positive(problem, n_rays)[seen], problem, cfg)


def pixel_rays(camera: Camera, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame origin (3,) and unit directions (n, 3) of rays through pixel centres."""
    K_inv = np.linalg.inv(camera.K)
    pix = np.stack([cols + 0.5, rows + 0.5, np.ones(len(rows))], 1)  # (n, 3)
    d_cam = pix @ K_inv.T
    R, t = camera.R_array, camera.t_array
    d_world = d_cam @ R  # R^T d
    d_world /= np.linalg.norm(d_world, axis=1, keepdims=True)
    return -R.T @ t, d_world


def _reference_depth(depth: np.ndarray, body_visible: np.ndarray) -> np.ndarray:
    """Per pixel, this person's body depth there, or at the nearest pixel of their body."""
    from scipy.ndimage import distance_transform_edt

    if not body_visible.any():
        return np.full(depth.shape, np.nan)
    _, (iy, ix) = distance_transform_edt(~body_visible, return_indices=True)
    return depth[iy, ix]


def build_problem(model: SMPLicit, shape, posed: BodyOutput, target: GarmentTarget,
                  camera: Camera, depth: np.ndarray, body_visible: np.ndarray,
                  cfg: FitConfig, rng: np.random.Generator) -> _Problem | None:
    """Ray samples of one garment, pulled back to the canonical pose; None without pixels.

    Rays go through up to ``cfg.positive_rays`` pixels of the garment and
    ``cfg.negative_rays`` negative pixels near the person; each carries
    ``cfg.samples_per_ray`` stratified points in a depth band around the person's body
    (from ``REACH`` in front of it to just behind its visible surface; off the body, around
    the nearest body pixel's depth). Points hidden by any body are dropped.
    """
    body = model.body
    pos_r, pos_c = np.nonzero(target.positive)
    if len(pos_r) == 0:
        return None
    # Negative pixels worth looking at: near this person (the garment could plausibly be there).
    ys, xs = np.nonzero(target.positive | body_visible)
    pad = 25
    box = np.zeros_like(target.negative)
    box[max(ys.min() - pad, 0):ys.max() + pad, max(xs.min() - pad, 0):xs.max() + pad] = True
    # Negative rays: a share from a band around the garment's outline, where the silhouette
    # is decided; a share through the person's own other pixels (where a wrong sleeve or a
    # closed jacket shows); the rest anywhere near the person.
    from scipy.ndimage import binary_dilation

    band = binary_dilation(target.positive, iterations=cfg.boundary_band_px) & target.negative
    own = (np.zeros_like(band) if target.person_negative is None or cfg.person_fraction <= 0
           else target.person_negative & target.negative & ~band)
    pick = rng.permutation(len(pos_r))[: cfg.positive_rays]
    pos_r, pos_c = pos_r[pick], pos_c[pick]
    n_band = round(cfg.negative_rays * cfg.band_fraction)
    n_own = min(round(cfg.negative_rays * cfg.person_fraction), int(own.sum()))
    groups = ((band, n_band), (own, n_own),
              (target.negative & box & ~band & ~own, cfg.negative_rays - n_band - n_own))
    neg_r, neg_c = [], []
    for region, n in groups:
        rr, cc = np.nonzero(region)
        sel = rng.permutation(len(rr))[:max(n, 0)]
        neg_r.append(rr[sel])
        neg_c.append(cc[sel])
    neg_r, neg_c = np.concatenate(neg_r), np.concatenate(neg_c)
    rows, cols = np.r_[pos_r, neg_r], np.r_[pos_c, neg_c]
    n_rays, S = len(rows), cfg.samples_per_ray
    ref = _reference_depth(depth, body_visible)[rows, cols]
    on_body = body_visible[rows, cols]
    reach = REACH[target.cluster]
    near = ref - reach
    far = np.where(on_body, ref + cfg.depth_margin, ref + reach)
    t = (np.arange(S)[None] + rng.random((n_rays, S))) / S  # stratified in [0, 1)
    # On the body, garments hug it: samples are quadratically denser towards the body's
    # surface (sub-millimetre spacing there), so that the closest sample to a tight garment's
    # surface is close and min |C| can reach ~0 without fattening the field. Off the body the
    # garment could be anywhere in the band: uniform.
    t = np.where(on_body[:, None], 1.0 - (1.0 - t) ** 2, t)
    z = near[:, None] + t * (far - near)[:, None]  # camera-z depth of each sample
    origin, dirs = pixel_rays(camera, rows, cols)
    cos = dirs @ camera.R_array[2]  # camera z per unit length along the ray
    world = origin + dirs[:, None, :] * (z / cos[:, None])[..., None]  # (n_rays, S, 3)
    hidden = z > depth[rows, cols][:, None] + cfg.depth_margin
    spec = model.spec(target.cluster)
    with torch.no_grad():
        canon = body.canonical(shape, spec.canonical_pose)
        pts = body.unskin_points(torch.from_numpy(world.reshape(1, -1, 3)).float(), canon,
                                 posed)[0]
    keep = torch.from_numpy(~hidden.reshape(-1) & np.isfinite(z).reshape(-1))
    ray = torch.arange(n_rays).repeat_interleave(S)
    is_pos = ray < len(pos_r)
    pts, ray, is_pos = pts[keep], ray[keep], is_pos[keep]
    if not is_pos.any():
        return None
    # From the garment's own rays: the negative ones reach over the whole person.
    depth_axis = _canonical_depth_axis(
        pts[is_pos], torch.from_numpy(world.reshape(-1, 3)).float()[keep][is_pos], camera)
    mirrored = torch.zeros(len(pts), dtype=torch.bool)
    if target.cluster == "shoes":  # right-foot points read the left shoe's field, mirrored
        mirrored = pts[:, 0] < 0
        pts = pts * torch.where(mirrored[:, None], torch.tensor([-1.0, 1, 1]), torch.ones(3))
    weights = model.cluster(target.cluster)
    cverts = model.cluster_verts(target.cluster, shape)
    uv = np.stack([cols, rows], 1)[ray.numpy()] + 0.5
    mlp = _point_mlp(weights.decoder, cverts)
    with torch.no_grad():
        features = _point_features(mlp, pts)
    return _Problem(
        target=target, canon_points=pts, pixel=ray, is_positive=is_pos, features=features,
        cluster_verts=cverts, uv=uv,
        iso_mm=model.mesh_iso_mm(target.cluster, shape, cfg.mesh_resolution),
        point_mlp=mlp, mirrored=mirrored, depth_axis=depth_axis,
    )


def _canonical_depth_axis(canon: torch.Tensor, world: torch.Tensor, camera: Camera,
                          ) -> torch.Tensor:
    """The camera's viewing axis in the garment's canonical frame (3,), unit: the linear map
    world ~ A canon + b fitted to the garment's points (N, 3) each (near one joint the
    skinning is nearly rigid), a = A^T r / |A^T r| for the camera's axis r. An offset along
    it moves the garment in depth only, which one image does not see. canon, world: (N, 3)
    the same points in both frames (N >= 4, not all in one plane)."""
    x = torch.cat([canon, torch.ones(len(canon), 1)], 1).double()
    m = torch.linalg.lstsq(x, world.double()).solution  # (4, 3): world = x @ m
    axis = m[:3] @ torch.tensor(camera.R_array[2], dtype=torch.float64)  # A^T r
    return (axis / axis.norm().clamp_min(1e-12)).float()


def _candidates(model: SMPLicit, target: GarmentTarget, cfg: FitConfig, seed: int,
                regressed: GarmentCode | None = None) -> tuple[list[GarmentCode], bool]:
    """Starting codes of one garment: the open jacket (and its ``coat_sleeve_starts``) for a
    coat; otherwise the mean, the prototypes and, for ``cfg.search_clusters``, the
    ``regressed`` code where there is one (``cfg.start: regress``), else ``cfg.search_codes``
    draws from the latent statistics (seeded). Also whether there is more than one start
    worth racing (sleeve variants, draws or the regressed code)."""
    weights = model.cluster(target.cluster)
    if target.garment_class == "coat" and "open-jacket" in weights.prototypes:
        jacket = model.prototype("open-jacket")
        if not cfg.coat_sleeve_starts or "z_cut_pca" not in weights.latents:
            return [jacket], False
        # Its sleeves shortened and lengthened (the first z_cut direction moves the sleeves):
        # from long sleeves alone Adam never reaches a sleeveless open shirt.
        return [jacket] + [model.pca_edit(jacket, 0, a) for a in cfg.coat_sleeve_starts], True
    cands = [model.mean_code(target.cluster)]
    if cfg.init_from_prototypes:
        cands += [model.prototype(n) for n in weights.prototypes]
    if regressed is not None:
        gen = torch.Generator().manual_seed(seed)
        for i in range(cfg.regress_draws):
            code = model.sample(target.cluster, gen, cfg.regress_spread, around=regressed)
            cands.append(GarmentCode(code.cluster, code.z_cut, code.z_style, f"regressed~{i}"))
        return [regressed] + cands, True
    if (cfg.search_codes > 0 and target.cluster in cfg.search_clusters
            and "z_style_std" in weights.latents):
        gen = torch.Generator().manual_seed(seed)
        for i in range(cfg.search_codes):
            code = model.sample(target.cluster, generator=gen)
            cands.append(GarmentCode(code.cluster, code.z_cut, code.z_style, f"search{i}"))
        return cands, True
    return cands, False


def _regressed(model: SMPLicit, shape, posed: BodyOutput, camera: Camera,
               target: GarmentTarget, cfg: FitConfig) -> GarmentCode | None:
    """The start regressor's code for a garment, where ``cfg.start`` asks for one and the
    cluster has a regressor (not for coats: they start from the open jacket)."""
    if (cfg.start != "regress" or target.cluster not in cfg.search_clusters
            or target.garment_class == "coat"):
        return None
    start = model.cluster(target.cluster).start
    if start is None:
        return None
    return start.predict(model, shape, posed, camera, target.positive, target.negative)


def _subset(problem: _Problem, fraction: float, seed: int) -> _Problem:
    """The problem restricted to a random share of its rays (all of a kept ray's points)."""
    n_rays = int(problem.pixel.max()) + 1
    if fraction >= 1.0 or n_rays < 20:
        return problem
    gen = torch.Generator().manual_seed(seed)
    keep_ray = torch.rand(n_rays, generator=gen) < fraction
    keep = keep_ray[problem.pixel]
    if not (keep & problem.is_positive).any():
        return problem
    # Renumber the kept rays densely: _loss sizes its per-ray minima by the largest index.
    new_index = torch.cumsum(keep_ray.long(), 0) - 1
    return dataclasses.replace(
        problem, canon_points=problem.canon_points[keep], pixel=new_index[problem.pixel[keep]],
        is_positive=problem.is_positive[keep], features=problem.features[keep],
        uv=problem.uv[keep.numpy()], mirrored=problem.mirrored[keep])


def _losses(net, problem: _Problem, cands: list[GarmentCode], cfg: FitConfig,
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
            zc, zs = _code_tensors(cands[i:i + chunk])
            out.append(_loss(_trunk(net, problem.cluster_verts, zc, zs, features, dtype),
                             problem, cfg))
    return torch.cat(out)


def _best_starts(net, problem: _Problem, ranking: _Problem | None,
                 cands: list[GarmentCode], cfg: FitConfig,
                 seed: int = 0) -> tuple[list[int], float]:
    """Indices of the starting codes, best first, and the best's data term on all the rays.
    Without a search (``ranking`` None): the one best candidate on all the rays. With one:
    the ``cfg.race_starts`` best on the ``ranking`` share of the rays (after a first screening
    of every code on ``cfg.screen_ray_fraction`` of the rays, seeded by ``seed``); the race
    that follows (on the ranking rays) decides among them."""
    if ranking is None:
        losses = _losses(net, problem, cands, cfg)
        return [int(losses.argmin())], float(losses.min())
    pool = list(range(len(cands)))
    if 0 < cfg.screen_ray_fraction < cfg.search_ray_fraction and len(cands) > cfg.screen_keep:
        screen = _subset(ranking, cfg.screen_ray_fraction / cfg.search_ray_fraction, seed)
        pool = [int(i) for i in _losses(net, screen, cands, cfg).argsort()[:cfg.screen_keep]]
    ranked = _losses(net, ranking, [cands[i] for i in pool], cfg).argsort()
    starts = [pool[int(i)] for i in ranked[:max(cfg.race_starts, 1)]]
    return starts, float(_losses(net, problem, [cands[starts[0]]], cfg)[0])


@dataclass
class _GarmentState:
    """One garment during the fit: its codes (B starts while racing, then 1)."""

    problem: _Problem
    net: torch.nn.Module
    z_cut: torch.Tensor | None  # (B, n_z_cut)
    z_style: torch.Tensor  # (B, n_z_style)
    names: list[str]  # (B,) where each start came from
    init_loss: float
    race: _Problem  # the rays the starts race on (the problem itself without a race)
    cfg: FitConfig  # the fitting parameters of its class (``FitConfig.for_class``)
    theta: torch.Tensor | None = None  # (B, 3) offsets, delta = offset_max * tanh(theta)
    nearest: torch.Tensor | None = None  # (B, R) each ray's nearest point, the last step's
    stopped: bool = False  # its loss settled (``FitConfig.stop_patience``): no more steps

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
        not seen; ``_canonical_depth_axis``)."""
        if self.theta is None:
            return None
        delta = self.cfg.offset_max * torch.tanh(self.theta)
        axis = self.problem.depth_axis
        return delta - (delta @ axis)[:, None] * axis

    def twin(self) -> _GarmentState:
        """This garment's fit with the offset: the same codes as fresh leaves, theta 0."""
        z_cut, z_style = (None if self.z_cut is None
                          else self.z_cut.detach().clone().requires_grad_(True),
                          self.z_style.detach().clone().requires_grad_(True))
        return dataclasses.replace(
            self, z_cut=z_cut, z_style=z_style, names=list(self.names),
            theta=torch.zeros(z_style.shape[0], 3, requires_grad=True), stopped=False)

    def keep(self, b: int) -> None:
        """End the race: go on from start ``b`` alone."""
        self.z_cut = (None if self.z_cut is None
                      else self.z_cut[b:b + 1].detach().requires_grad_(True))
        self.z_style = self.z_style[b:b + 1].detach().requires_grad_(True)
        if self.theta is not None:
            self.theta = self.theta[b:b + 1].detach().requires_grad_(True)
        self.names = self.names[b:b + 1]
        self.nearest = None  # they were the race's rays


def _settled(curve: list[float], patience: int, tolerance: float) -> bool:
    """Whether the last ``patience`` values of a loss curve improved on the best of the (at
    least five) values before them by less than ``tolerance`` (relative)."""
    if len(curve) < patience + 5:
        return False
    before = min(curve[:-patience])
    return min(curve[-patience:]) > (1.0 - tolerance) * before


def _code_tensors(codes: list[GarmentCode]) -> tuple[torch.Tensor | None, torch.Tensor]:
    """(z_cut (B, n_z_cut) or None, z_style (B, n_z_style)) of B codes of one cluster."""
    z_style = torch.stack([c.z_style for c in codes])
    z_cut = None if codes[0].z_cut is None else torch.stack([c.z_cut for c in codes])
    return z_cut, z_style


def _stack(codes: list[GarmentCode]) -> tuple[torch.Tensor | None, torch.Tensor]:
    """``_code_tensors`` as fresh leaves for Adam."""
    z_cut, z_style = _code_tensors(codes)
    return (None if z_cut is None else z_cut.clone().requires_grad_(True),
            z_style.clone().requires_grad_(True))


def fit_person(model: SMPLicit, shape: torch.Tensor, posed: BodyOutput,
               targets: list[GarmentTarget], camera: Camera, depth: np.ndarray,
               body_visible: np.ndarray, cfg: FitConfig = FitConfig(),
               ) -> tuple[list[GarmentFit], dict]:
    """Fit every garment of one person at once (one Adam over all their codes).

    Args:
        shape (1, S), posed: the person's body; targets: one per garment class to fit;
        camera; depth (H, W) camera-z of the nearest body surface per pixel (inf where none);
        body_visible (H, W) bool pixels where this person's body is the nearest surface.
    Returns:
        the fits, and debug data (loss curves, projected points per garment).
    """
    configs = [cfg.for_class(t.garment_class) for t in targets]
    # Each class's rays, searched codes and race rays from streams of its own: the other
    # garments of the person, their order and their per_class values do not move them.
    keys = [zlib.crc32(t.garment_class.encode()) for t in targets]
    problems = [build_problem(model, shape, posed, t, camera, depth, body_visible, c,
                              np.random.default_rng([cfg.seed, key]))
                for t, c, key in zip(targets, configs, keys, strict=True)]
    fits, state = [], []
    for problem, c, key in zip(problems, configs, keys, strict=True):
        if problem is None:
            continue
        net = model.cluster(problem.target.cluster).decoder
        for p in net.parameters():
            p.requires_grad_(False)
        cands, searched = _candidates(model, problem.target, c, seed=cfg.seed * 2**32 + key,
                                      regressed=_regressed(model, shape, posed, camera,
                                                           problem.target, c))
        # A search ranks its codes, and the best race, on one share of the rays: the race
        # only has to tell starts apart.
        ranking = (_subset(problem, c.search_ray_fraction, seed=cfg.seed * 2**32 + key)
                   if searched else None)
        starts, init_loss = _best_starts(net, problem, ranking, cands, c,
                                         seed=cfg.seed * 2**32 + key + 1)
        z_cut, z_style = _stack([cands[i] for i in starts])
        state.append(_GarmentState(problem, net, z_cut, z_style, [cands[i].name for i in starts],
                                   init_loss, problem if len(starts) == 1 else ranking, c))
        if c.offset_max > 0 and len(starts) == 1:  # no race: the twin starts now
            state.append(state[-1].twin())
    curves: list[list[float]] = [[] for _ in state]
    # One Adam per garment (Adam is per element, so this equals one over all codes): ending a
    # race restarts only the optimiser of the garment that raced.
    opts = [s.optimizer() for s in state]
    last: list[np.ndarray] = [np.zeros(1) for _ in state]  # data term per start, latest
    for it in range(max((s.cfg.iterations for s in state), default=0)):
        total, active = 0.0, []
        for k, s in enumerate(state):
            c = s.cfg
            if it >= c.iterations or s.stopped:  # this garment is done; the others go on
                continue
            if c.stop_patience and _settled(curves[k][c.race_iterations:], c.stop_patience,
                                            c.stop_tolerance):
                s.stopped = True
                continue
            if it == c.race_iterations and s.z_style.shape[0] > 1:  # its race is over
                b = int(np.argmin(last[k])) if it else 0
                s.keep(b)
                opts[k] = s.optimizer()
                if c.offset_max > 0:  # the twin with the offset goes on from the winner
                    state.append(s.twin())  # and takes its first step in this iteration
                    opts.append(state[-1].optimizer())
                    curves.append(list(curves[k]))
                    last.append(last[k][b:b + 1])
            decay = (c.final_lr / c.lr) ** (1.0 / max(c.iterations - 1, 1))
            for group in opts[k].param_groups:
                group["lr"] = group["initial_lr"] * decay**it
            on = s.race if s.z_style.shape[0] > 1 else s.problem
            if c.objective != "paper":  # only the silhouette objective has nearest points
                refresh = c.race_refresh if it < c.race_iterations else c.nearest_refresh
                full = (s.nearest is None or c.nearest_window == 0 or it % refresh == 0
                        or it == c.race_iterations)
                s.nearest = _nearest(s.net, on, s.z_cut, s.z_style, c, s.delta(), None if full
                                     else _window(on, s.nearest, c.nearest_window))
            data = _data_term(s.net, on, s.z_cut, s.z_style, c, s.delta(),
                              nearest=s.nearest)  # (B,) per start
            reg = (s.z_style**2).sum(1) + ((s.z_cut**2).sum(1) if s.z_cut is not None
                                           else 0.0)
            total = total + (data + c.lambda_z * reg).sum()
            if s.theta is not None:
                total = total + c.offset_prior * (s.theta**2).sum()
            last[k] = data.detach().numpy()
            curves[k].append(float(data.detach().min()))
            active.append(opts[k])
        if not active:  # every garment has stopped
            break
        for opt in active:
            opt.zero_grad(set_to_none=True)
        total.backward()
        for opt in active:
            opt.step()
    final = [curves[k][-1] if curves[k] else s.init_loss for k, s in enumerate(state)]
    kept: dict[int, int] = {}  # id of the problem -> its state kept
    for k, s in enumerate(state):  # the one without the offset comes first
        other = kept.get(id(s.problem))
        if other is None or final[k] < s.cfg.offset_keep_ratio * final[other]:
            kept[id(s.problem)] = k
    for s in state:
        for p in s.net.parameters():
            p.requires_grad_(True)
    for k in kept.values():
        s = state[k]
        b = int(np.argmin(last[k])) if s.cfg.iterations else 0  # a race that never ended
        paired = [final[j] for j, t in enumerate(state) if t.problem is s.problem and j != k]
        fits.append(GarmentFit(
            garment_class=s.problem.target.garment_class, cluster=s.problem.target.cluster,
            z_cut=None if s.z_cut is None else s.z_cut[b].detach().tolist(),
            z_style=s.z_style[b].detach().tolist(),
            loss=final[k], initial_loss=s.init_loss,
            init=s.names[b], iterations=len(curves[k]), num_points=len(s.problem.pixel),
            num_positive_pixels=int(s.problem.target.positive.sum()),
            offset=None if s.theta is None else s.delta()[b].detach().tolist(),
            paired_loss=paired[0] if paired else None,
        ))
    debug = {"curves": {state[k].problem.target.garment_class: curves[k]
                        for k in kept.values()},
             "points": {state[k].problem.target.garment_class:
                        (state[k].problem.uv, state[k].problem.is_positive.numpy())
                        for k in kept.values()}}
    return fits, debug
