"""Labels for scan points that have none: the rule ``scan.fit`` applies after the body fit.

Each point is measured against the fitted posed body: its nearest body vertex (and that
vertex's part, ``BodyModel.part_labels``, and rest-pose height) and its offset along that
vertex's normal. Then, in order:

1. offset below ``skin_distance`` (or inside the body): **skin**;
2. the nearest vertex on the head: **hair**; on a hand: skin (gloves are not modelled); on a
   foot: **shoes** (hair and shoes only when ``region_share`` of their region's points are
   clothed, else the region is skin);
3. on an arm, or on the torso above ``waist_offset`` over the spine1 joint (rest pose, where
   the procedural pants end): **upper**; on a leg or the torso below: **lower**;
4. lower points are a **skirt**'s when more than ``skirt_share`` of those on the legs stand
   farther than ``skirt_distance`` off the body (a skirt hangs clear of the legs; trousers
   follow them), else **pants**'';
5. points farther off the body than their class's reach (``REACH``) are left unlabelled
   (stray points, an object held): they enter no garment;
6. each label is replaced by the most common one among the point's ``vote_neighbours``
   nearest points (labels are smooth; a single stray skin point on a shirt is noise).

A top long enough to cover the hips is first split at the waist by rule 3; ``scan.fit``
then reassigns the points of the torso and legs to whichever fitted garment's surface is
nearer and fits again (``ScanFitConfig.reassign``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial import cKDTree

from smplicit.body import BodyModel
from smplicit.body.joints import JOINT, PART
from smplicit.geometry.layers import vertex_normals
from smplicit.synth.scans import SCAN_LABELS

UNLABELLED = -1


@dataclass(frozen=True)
class AssignConfig:
    """The rule that labels scan points without labels (see the module doc)."""

    skin_distance: float = 0.004
    """Metres off the body below which a point is skin."""
    region_share: float = 0.5
    """Hair (shoes) are there only when at least this share of the points nearest the
    head (feet) stand off it: a body fit a few mm off the bare scalp or soles must not
    make hair or shoes of them."""
    waist_offset: float = 0.02
    """Metres above the spine1 joint (rest pose) where upper and lower garments meet."""
    skirt_distance: float = 0.06
    """Metres off the body beyond which a leg point hangs clear of the legs."""
    skirt_share: float = 0.15
    """Share of such leg points above which the lower garment is a skirt."""
    reach: dict[str, float] = field(default_factory=lambda: {
        "upper": 0.15, "coat": 0.2, "pants": 0.12, "skirt": 0.4, "hair": 0.25, "shoes": 0.06})
    """Garment class -> metres off the body beyond which a point is not that garment's."""
    vote_neighbours: int = 12
    """Neighbours of the majority vote (1: no vote)."""


@dataclass(frozen=True, eq=False)
class BodyRelation:
    """Each scan point against the fitted body: nearest vertex (N,) int64 and its offset
    along that vertex's normal (N,) metres, positive outside."""

    vertex: np.ndarray
    offset: np.ndarray


def relate_to_body(points: np.ndarray, body_vertices: np.ndarray,
                   faces: np.ndarray) -> BodyRelation:
    """Nearest body vertex and normal offset of points (N, 3) to a posed body (V, 3)."""
    normals = vertex_normals(body_vertices, faces)
    _, i = cKDTree(body_vertices).query(points, workers=1)
    offset = np.einsum("ij,ij->i", points - body_vertices[i], normals[i])
    return BodyRelation(np.asarray(i, np.int64), offset)


def assign_labels(points: np.ndarray, body: BodyModel, shape: torch.Tensor,
                  body_vertices: np.ndarray, cfg: AssignConfig,
                  labels: np.ndarray | None = None) -> np.ndarray:
    """(N,) int64 labels (``SCAN_LABELS``, -1 unlabelled) of points (N, 3) world metres on
    the fitted posed body (V, 3) of ``shape`` (1, S). Points already labelled in ``labels``
    (N,) keep theirs; only the -1 ones (all, with None) are assigned."""
    rel = relate_to_body(points, body_vertices, body.faces.numpy())
    part = body.part_labels.numpy()[rel.vertex]
    with torch.no_grad():
        rest = body.rest(shape)
    rest_y = rest.vertices[0, :, 1].numpy()[rel.vertex]
    waist = float(rest.joints[0, JOINT["spine1"], 1]) + cfg.waist_offset
    ids = {name: i for i, name in enumerate(SCAN_LABELS)}
    out = np.full(len(points), ids["skin"], np.int64)
    clothed = rel.offset >= cfg.skin_distance
    is_part = lambda *names: np.isin(part, [PART[n] for n in names])
    lower = clothed & (is_part("left_leg", "right_leg") | (is_part("torso") & (rest_y < waist)))
    for name, parts in (("hair", ("head",)), ("shoes", ("left_foot", "right_foot"))):
        region = is_part(*parts)
        if region.any() and np.mean(clothed[region]) >= cfg.region_share:
            out[clothed & region] = ids[name]
    out[clothed & (is_part("left_arm", "right_arm") | (is_part("torso") & (rest_y >= waist)))] = \
        ids["upper"]
    legs = lower & is_part("left_leg", "right_leg")
    skirt = legs.any() and np.mean(rel.offset[legs] > cfg.skirt_distance) > cfg.skirt_share
    out[lower] = ids["skirt" if skirt else "pants"]
    for name, reach in cfg.reach.items():
        out[(out == ids[name]) & (rel.offset > reach)] = UNLABELLED
    if cfg.vote_neighbours > 1:
        out = _majority(points, out, cfg.vote_neighbours)
    if labels is not None:
        out = np.where(np.asarray(labels) == UNLABELLED, out, labels)
    return out


def _majority(points: np.ndarray, labels: np.ndarray, k: int) -> np.ndarray:
    """Each label replaced by the most common among its k nearest points (itself included)."""
    _, idx = cKDTree(points).query(points, k=min(k, len(points)), workers=1)
    votes = labels[idx] + 1  # -1 .. L-1 -> 0 .. L
    counts = np.stack([(votes == c).sum(1) for c in range(len(SCAN_LABELS) + 1)], 1)
    return counts.argmax(1).astype(np.int64) - 1
