"""``FitConfig``: the parameters of fitting one person's garment codes."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from smplicit.core.clusters import GARMENT_CLASSES
from smplicit.core.precision import check_dtype_name, resolved_name


@dataclass(frozen=True)
class FitConfig:
    """Fitting of the garment codes of one person (paper Eq. 2)."""

    iterations: int = 50
    """Adam iterations, at most (``stop_patience``); the original used 200."""
    stop_patience: int = 8
    """Iterations without a ``stop_tolerance`` gain that stop a garment; 0: off. That is, a
    garment stops once its data term has improved on its best by less than ``stop_tolerance``
    over this many iterations after its race (``has_settled``; 0: always ``iterations``).
    Its learning rate follows the schedule of ``iterations`` all the same.
    Measured on the development sets: 32 iterations of 50 on average, ending 1.3 % above
    the full schedule's data term (``docs/experiments.md``)."""
    stop_tolerance: float = 0.01
    """Relative improvement that counts, for ``stop_patience``."""
    lr: float = 0.05
    """Initial learning rate of z (the original: 0.01)."""
    final_lr: float = 3e-4
    """Learning rate reached at the last iteration (exponential decay). The original
    decays to 3e-4 as well."""
    lambda_z: float = 1e-3
    """Weight of the code's prior (``prior``)."""
    prior: str = "zero"
    """What ``lambda_z`` pulls the code towards: ``zero`` (|z|^2, the paper's Eq. 2),
    ``latent`` (the sum of ((z - mean) / std)^2 over the cluster's latent statistics) or
    ``start`` (((z - start) / std)^2: each code stays near the start the ranking chose from
    the view, a whole plausible garment, where the image says nothing); |z|^2 for weights
    without statistics. For hair, zero is a short cut: |z|^2 shortens hair where the image
    cannot see its length."""
    negative_weight: float = 1.0
    """Weight of the background / other-class term."""
    objective: str = "silhouette"
    """``silhouette`` (per-ray minima hinged at the meshed iso level) or ``paper`` (Eq. 2 as
    written: min |C| on garment pixels, |C - d_max| elsewhere); see ``fit_loss``."""
    mesh_resolution: int = 128
    """Meshing grid of the garments (keep equal to mesh_layers.resolution): the silhouette
    objective's threshold is the level meshed on that grid (``SMPLicit.mesh_iso_mm``)."""
    positive_rays: int = 350
    """Rays through pixels of the garment (a random subset when there are more)."""
    negative_rays: int = 250
    """Rays through negative pixels near the person."""
    samples_per_ray: int = 16
    """Stratified points per ray, in a depth band around the body."""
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
    coat_regress: bool = True
    """Rank the upper garments' start regressor's code for a coat's mask too (and
    ``regress_draws`` around it), with the open jacket and its sleeve starts (``start:
    regress``): the jacket's starts keep its long torso and sleeves, and Adam does not reach
    a cropped jacket or a vest from them. False: the jacket's starts alone."""
    start: str = "regress"
    """How the starts of ``search_clusters`` are found: ``regress`` reads one code off the
    garment's mask with the cluster's start regressor (``smplicit.core.start_regressor``, trained
    by ``smplicit.training.starts``) and ranks it, ``regress_draws`` codes around it, the mean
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
    ``smplicit.core.precision``), ``float32`` or ``bfloat16``; the race and the fit stay float32.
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
    race_prototypes: bool = False
    """Where nothing is searched or regressed, race the ``race_starts`` best of the mean and
    the prototypes too, rather than go on from the best-ranked one alone."""
    race_iterations: int = 10
    """Iterations of the race; then each garment goes on from its best start alone."""
    offset_max: float = 0.0
    """Metres a garment may move in its canonical frame, to make up for the body estimate's
    error: ``delta = offset_max * tanh(theta)`` per axis, less its part along the camera's
    axis (depth, which one image does not see; ``canonical_depth_axis``); theta is fitted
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
            "hair": {"negative_weight": 2.0, "offset_max": 0.05, "offset_keep_ratio": 0.62,
                     "prior": "start", "race_prototypes": True, "race_starts": 3},
            "upper": {"offset_max": 0.03},
            "skirt": {"start": "search", "screen_keep": 16, "race_starts": 4}})
    """Per garment class (upper, coat, pants, skirt, hair, shoes), values that replace the
    fields above for the garments of that class, e.g. ``{"hair": {"positive_rays": 500}}``
    (``for_class``). Every garment of a person still runs in the same Adam loop: a class
    with more ``iterations`` goes on alone once the others have stopped. Giving it replaces
    the whole mapping (keep hair's entry). Hair weighs its negative pixels double: its
    positive ones are few (100-500 pixels a head) and the fitted hair spread past them, beside
    the face. Hair's length behind the back is mostly hidden: its three starts (the mean,
    short and long hair) race, and each stays near its start (``prior: start``) where the
    view says nothing; |z|^2 shortened long hair (zero is a short cut), and no prior at all
    let unseen hair grow.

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
        if self.prior not in ("zero", "latent", "start"):
            raise ValueError(f"prior must be 'zero', 'latent' or 'start', got {self.prior!r}")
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
