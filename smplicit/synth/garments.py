"""Procedural garments on the canonical body of any shape: the public entry points.

``make_garment(body, shape, cluster, params)`` builds one open triangle surface in the
cluster's canonical pose (upper, hair, shoes: T-pose; pants, skirt: A-pose); construction is
deterministic, so ``sample_garment`` with a seeded generator is too. How each garment is
made:

- upper: the skin of torso and arms cut by the sleeve plane (an armhole when sleeveless), a
  neck cylinder with a front scoop and the hem height, lifted off the skin (looser toward
  the hem); hems below the crotch continue as a tube hung around both legs; an open jacket
  is then split down the front midline;
- pants: the skin from a waistband down each leg to a plane across the leg, lifted;
- skirt: rings hung from the waist, each enclosing the convex hull of the body's
  cross-sections above it plus a margin and the flare;
- shoes: each foot below an opening height, lifted off the skin and out of the foot's
  convex hull (spanning toes and arch), thicker at the sole and toes; left and right are
  the parts ``left`` and ``right`` of one mesh;
- hair: the scalp above a hairline, thicker toward the crown; longer hair adds a sheet
  falling from the back of the hairline behind the neck and back.
"""

from __future__ import annotations

import numpy as np
import torch

from smplicit.body import BodyModel
from smplicit.synth.garment_body import BodyContext, body_context
from smplicit.synth.garment_fitted import (
    open_front_field,
    pants_surface,
    shoe_surface,
    upper_fitted,
    upper_offset,
)
from smplicit.synth.garment_hair import hair_cap_surface, hair_sheet
from smplicit.synth.garment_hanging import (
    attach_rows,
    covered_by,
    hanging_tube,
    skirt_surface,
)
from smplicit.synth.garment_mesh import (
    boundary_loops,
    clip_mesh,
    smoothing_operator,
    taubin_smooth,
)
from smplicit.synth.garment_params import (
    CLUSTER_POSE,
    CLUSTERS,
    PARAMS_OF_CLUSTER,
    Garment,
    GarmentParams,
    HairParams,
    PantsParams,
    ShoeParams,
    SkirtParams,
    UpperParams,
    garment_kind,
)

# A built garment before packaging: vertices, faces, covered body vertices, part of each vertex.
_Built = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]
# Hair shorter than this (HairParams.length) is the cap alone, without a hanging sheet.
MIN_SHEET_LENGTH = 0.03


def _build_upper(ctx: BodyContext, p: UpperParams) -> _Built:
    frame, fitted, y_cut = upper_fitted(ctx, p)
    vertices, faces, covered = fitted.vertices, fitted.faces, fitted.covered
    y_hem = frame.hem_height(p)
    if y_hem < y_cut - 1e-6:
        hem = min(boundary_loops(faces), key=lambda loop: vertices[loop, 1].mean())
        offset = upper_offset(frame, p, y_hem)

        def looseness(y: float) -> float:
            return float(offset(np.array([[0.0, y, 0.0]]))[0])

        rows = hanging_tube(ctx, vertices[hem], y_hem, looseness)
        vertices, faces = attach_rows(vertices, faces, hem, rows, closed=True)
        # Smooth the kink where the body-hugging part meets the hanging tube.
        operator = smoothing_operator(len(vertices), faces)
        vertices = ctx.push_outside(taubin_smooth(vertices, operator, 4))
        tube_covered = covered_by(ctx, vertices, faces, (y_hem, y_cut), 0.5)
        covered = np.union1d(covered, tube_covered)
    if p.open_front:
        keep = open_front_field(frame, p)
        clipped = clip_mesh(vertices, faces, keep(vertices))
        vertices, faces = clipped.vertices, clipped.faces
        covered = covered[keep(ctx.vertices[covered]) >= 0]
    return vertices, faces, covered, None


def _build_pants(ctx: BodyContext, p: PantsParams) -> _Built:
    fitted = pants_surface(ctx, p)
    return fitted.vertices, fitted.faces, fitted.covered, None


def _build_skirt(ctx: BodyContext, p: SkirtParams) -> _Built:
    vertices, faces, covered = skirt_surface(ctx, p)
    return vertices, faces, covered, None


def _build_shoes(ctx: BodyContext, p: ShoeParams) -> _Built:
    left, right = shoe_surface(ctx, p, "left"), shoe_surface(ctx, p, "right")
    vertices = np.concatenate([left.vertices, right.vertices])
    faces = np.concatenate([left.faces, right.faces + len(left.vertices)])
    part = np.repeat([0, 1], [len(left.vertices), len(right.vertices)])
    return vertices, faces, np.union1d(left.covered, right.covered), part


def _build_hair(ctx: BodyContext, p: HairParams) -> _Built:
    head, cap = hair_cap_surface(ctx, p)
    vertices, faces, covered = cap.vertices, cap.faces, cap.covered
    if p.length >= MIN_SHEET_LENGTH:
        columns, rows = hair_sheet(ctx, head, cap, p)
        vertices, faces = attach_rows(vertices, faces, columns, rows, closed=False)
        vertices = ctx.push_outside(vertices)
        y_range = (float(rows[..., 1].min()), head.y_back)
        covered = np.union1d(covered, covered_by(ctx, vertices, faces, y_range, 0.15))
    return vertices, faces, covered, None


_BUILDERS = {
    "upper": _build_upper,
    "pants": _build_pants,
    "skirt": _build_skirt,
    "shoes": _build_shoes,
    "hair": _build_hair,
}


def make_garment(
    body: BodyModel, shape: torch.Tensor, cluster: str, params: GarmentParams
) -> Garment:
    """Build one garment on the canonical body of a shape.

    Args:
        body: the body model (``build_body_model()``).
        shape: (1, S) shape parameters of that model.
        cluster: ``upper | pants | skirt | hair | shoes``.
        params: the matching parameter set (``UpperParams`` for ``upper``, ...).
    Returns:
        A :class:`Garment` in the cluster's canonical pose (``CLUSTER_POSE``).
    """
    if cluster not in CLUSTERS:
        raise ValueError(f"cluster must be one of {CLUSTERS}, got {cluster!r}")
    expected = PARAMS_OF_CLUSTER[cluster]
    if not isinstance(params, expected):
        raise TypeError(f"{cluster} needs {expected.__name__}, got {type(params).__name__}")
    ctx = body_context(body, shape, CLUSTER_POSE[cluster])
    vertices, faces, covered, part = _BUILDERS[cluster](ctx, params)
    vertices = ctx.clear_faces(vertices, faces)
    return Garment(
        cluster=cluster,
        kind=garment_kind(params),
        params=params,
        vertices=vertices.astype(np.float32),
        faces=faces.astype(np.int64),
        canonical_pose=CLUSTER_POSE[cluster],
        covered_body_vertices=np.asarray(covered, dtype=np.int64),
        parts=("left", "right") if part is not None else ("all",),
        vertex_part=None if part is None else part.astype(np.int64),
    )


def sample_garment(
    body: BodyModel, shape: torch.Tensor, cluster: str, rng: np.random.Generator | int
) -> Garment:
    """A garment of a cluster with parameters drawn by ``<Params>.sample(rng)``; the same
    seed gives the same garment."""
    if cluster not in CLUSTERS:
        raise ValueError(f"cluster must be one of {CLUSTERS}, got {cluster!r}")
    rng = np.random.default_rng(rng)
    return make_garment(body, shape, cluster, PARAMS_OF_CLUSTER[cluster].sample(rng))


def garment_to_posed(
    body: BodyModel,
    garment: Garment,
    shape: torch.Tensor,
    pose: torch.Tensor,
    transl: torch.Tensor | None = None,
) -> np.ndarray:
    """Pose a garment with its body: each vertex follows the skinning of its nearest vertex
    of the canonical body (``body.skin_points``).

    Args:
        shape: (1, S) the shape the garment was built on; pose: (1, 24, 3) axis-angle;
        transl: (1, 3) metres or None.
    Returns:
        (V, 3) float32 garment vertices in the posed (world) frame.
    """
    source = body.canonical(shape, garment.canonical_pose)
    target = body(shape, pose, transl)
    points = torch.from_numpy(garment.vertices).to(source.vertices.dtype)[None]
    with torch.no_grad():
        posed = body.skin_points(points, source, target)
    return posed[0].cpu().numpy().astype(np.float32)
