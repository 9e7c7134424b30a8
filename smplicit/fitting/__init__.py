"""Fitting garment codes to a segmented image: the paper's Eq. 2, vectorised.

For one person and one garment: rays are cast through pixels of the garment and through
negative pixels near the person; points are sampled along each ray in a depth band around the
person's body, points hidden by a body are dropped (depth test), and the rest are pulled back
to the cluster's canonical pose (``unskin_points``). A ray's points are its pixel's points.
Eq. 2 (``objective: paper``): a pixel of the garment's class contributes the minimum over its
points of |C|; a pixel of background or of another class contributes |C - d_max| for its
points; pixels of other people and of classes that may lie over the garment (a coat over a
T-shirt) contribute nothing; plus lambda |z|^2. The default ``silhouette`` objective hinges the
same per-ray minima at the level that is meshed (see ``fit_loss`` for why).

Starts: Adam from a single start only refines the cut it starts from (from a T-shirt it
never reaches a crop top: the hinges give no gradient towards a cut far away), so each
garment first ranks the mean, the prototypes and ``search_codes`` draws from the latent
statistics on a share of its rays, the best ``race_starts`` run Adam side by side for
``race_iterations``, and the best of those goes on alone. With ``start: regress`` the hundred
draws give way to one code read off the garment's mask by the cluster's start regressor
(``smplicit.core.start_regressor``) and a few drawn around it, ranked and raced with the mean and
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

Modules: ``config`` (``FitConfig``), ``problem`` (targets, rays, ``build_problem``),
``decoder`` (the point branch once, the trunk per step), ``objective`` (``fit_loss``, nearest
points, ``data_term``), ``starts`` (candidates, ranking, the starts to race), ``person``
(``fit_person``: the Adam loop and the fits kept). After the meshing, ``outline_refine``
moves posed garment meshes so that their visible outlines sit on their pixels.
"""

from smplicit.fitting.config import FitConfig
from smplicit.fitting.decoder import (
    decoder_trunk,
    point_branch,
    point_branch_features,
    trunk_weights,
)
from smplicit.fitting.objective import (
    CodePrior,
    data_term,
    fit_loss,
    nearest_points,
    offset_points,
    ray_hinges,
    ray_is_positive,
    ray_minima,
    ray_window,
)
from smplicit.fitting.person import GarmentFit, fit_person, has_settled
from smplicit.fitting.problem import (
    REACH,
    BodyDepth,
    FitProblem,
    GarmentTarget,
    build_problem,
    pixel_rays,
    reference_depth,
)
from smplicit.fitting.starts import (
    best_starts,
    code_tensors,
    problem_subset,
    regressed_starts,
    stack_codes,
    start_candidates,
    start_losses,
)

__all__ = [
    "REACH",
    "BodyDepth",
    "CodePrior",
    "FitConfig",
    "FitProblem",
    "GarmentFit",
    "GarmentTarget",
    "best_starts",
    "build_problem",
    "code_tensors",
    "data_term",
    "decoder_trunk",
    "fit_loss",
    "fit_person",
    "has_settled",
    "nearest_points",
    "offset_points",
    "pixel_rays",
    "point_branch",
    "point_branch_features",
    "problem_subset",
    "ray_hinges",
    "ray_is_positive",
    "ray_minima",
    "ray_window",
    "reference_depth",
    "regressed_starts",
    "stack_codes",
    "start_candidates",
    "start_losses",
    "trunk_weights",
]
