"""Stage ``person_masks``: which pixels belong to which person, and who is fitted at all.

One person per body, one body per person:

1. **Repeats.** Two estimates whose posed vertices lie within ``repeat_mm`` of each other on
   average are one detection listed twice: the later is left out ("repeat of person k").
2. **Projection.** The remaining bodies are projected with the image's camera (exact index
   pass of all posed bodies, so nearer bodies hide farther ones).
3. **Instances.** With an instance map, every body is matched to the instance it overlaps
   most (Hungarian assignment on IoU between the body's visible silhouette and each
   instance); the person then owns that instance's pixels. An unmatched body that lies mostly
   inside an instance another body won (``share_coverage``), and covers a sizeable part of
   it that the winner's whole silhouette does not (``share_ratio``), is a neighbour the
   parser merged into that instance: the instance's pixels are split between them by which
   body is nearer (binary maps are the extreme case).
   Without an instance map, each connected region of labelled pixels stands for an
   instance (people who touch in the image form one, and are split as a merged one).
4. **Derived masks.** For a body no instance matches, the mask is derived: every labelled
   (non-background) pixel outside the instances already taken goes to the body that is
   nearest to the camera there, and a labelled pixel that no body covers (loose clothes,
   hair) to the closest body silhouette within ``assign_radius_px``. (Without an instance
   map such pixels go to the nearest body that matched a region: a body over no labelled
   region is a spectator.)
5. **Left out.** A body that owns fewer than ``min_person_pixels`` labelled pixels (a
   spectator the parse did not label, a detection whose instance another body won), or, with
   an instance map, a derived one whose silhouette is mostly unlabelled
   (``min_derived_share``: a spectator under parse noise), is left out with its reason; it
   is not refined, fitted, meshed or drawn.

Pixels of other people are *unknown* for a person's fitting, never negative: the fitting
stage reads ``owned`` and the other people's masks from this artifact.

Inputs: ``estimated_bodies`` (json, ``stages.body_registration``), ``garment_masks`` (npz),
``instances`` (npz).
Outputs: ``person_masks`` (npz) of the P people kept: ``ids`` (P,) int32, ``owned``
(P, H, W) bool, ``body_visible`` (P, H, W) bool, ``matched_instance`` (P,) int32 (0:
derived), ``match_iou`` (P,) float32, ``region`` (P,) str ("instance", "shared instance",
"derived"), ``lower_dropped`` (P,) str (``"skirt->pants"``: that person's skirt is not
fitted and its pixels are unknown for the pants, in the fit and the outline step,
``lower_share``; ``""``: none); and of the L people left out: ``left_out_ids`` (L,) int32,
``left_out_reasons`` (L,) str. Debug ``person_masks_preview`` (png).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.ndimage import distance_transform_edt, label
from scipy.optimize import linear_sum_assignment

from pipeline import Stage
from smplicit.body import BodyConfig
from smplicit.formats.label_maps import GarmentMasks
from smplicit.geometry.camera import image_camera
from stages.common import person_bodies

__all__ = ["STAGE", "Ownership", "OwnershipConfig", "PersonMasksConfig", "assign_pixels",
           "find_repeats", "instances_or_regions", "left_out_reasons", "lower_drop",
           "masks_for_person", "match_instances", "run"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OwnershipConfig:
    """Who owns which pixels, and who is left out (steps 3-5 of the module doc). Shared with
    ``body_registration``, which applies the same rules to detections before registering them:
    set both stages' ``ownership`` alike (``ownership.KEY=VALUE`` on the command line does)."""

    min_match_iou: float = 0.1
    """A body whose best instance overlaps it less than this (IoU) gets a derived mask."""
    assign_radius_px: float = 30.0
    """Derived masks: labelled pixels farther than this from every body stay unowned."""
    min_person_pixels: int = 30
    """A body owning fewer labelled pixels than this is left out (not fitted, not drawn); as
    ``fit_garments.fit.min_pixels``, the smallest garment fitted."""
    min_derived_share: float = 0.3
    """With an instance map, a body no instance matches keeps its derived mask only if
    labelled pixels cover this share of its visible silhouette: a person the map missed is
    labelled all over, a spectator under parse noise (speckle, bleeding) is not."""
    share_coverage: float = 0.5
    """Merged instances: an unmatched body with at least this fraction of its visible
    silhouette inside an instance another body won ..."""
    share_ratio: float = 0.3
    """... and with at least this many pixels there outside the winner's whole silhouette
    per pixel inside it, shares it."""


@dataclass(frozen=True)
class PersonMasksConfig:
    """Configures the ``person_masks`` stage."""

    body: BodyConfig = field(default_factory=BodyConfig)
    """Body model the estimates are posed with."""
    ownership: OwnershipConfig = field(default_factory=OwnershipConfig)
    """Instance matching, derived masks and who is left out."""
    repeat_mm: float = 60.0
    """Two bodies whose posed vertices are closer than this on average are one detection."""
    lower_share: float = 0.35
    """A person owning pants pixels and skirt pixels under this share of them wears the pants
    alone: the skirt is not fitted, and its pixels on that person are unknown for the pants
    (``lower_dropped``). A parser confuses the two neighbouring classes in blobs, and a
    neighbour's skirt bleeds into a person in shorts; fitted, such a skirt lies over the pants
    and hides them. The other way round is left alone: a few pants pixels under a skirt lie
    behind it (a blob there, or leggings). A short skirt over pants that show more than this
    share of it is lost. 0: off."""


def lower_drop(masks: GarmentMasks, mine: np.ndarray, share: float) -> str:
    """``"skirt->pants"`` or ``""``: whether the person owning ``mine`` (H, W) bool wears
    pants alone where the parse also shows a lesser skirt (``lower_share``)."""
    if share <= 0 or not {"pants", "skirt"} <= set(masks.classes):
        return ""
    pants, skirt = (int((masks.mask(c) & mine).sum()) for c in ("pants", "skirt"))
    return "skirt->pants" if 0 < skirt < share * pants else ""


def masks_for_person(masks: GarmentMasks, person_masks: dict[str, Any],
                     index: int) -> GarmentMasks:
    """The garment masks as person ``index`` (into ``ids``) is fitted and outlined: with
    their ``lower_dropped`` entry applied (absent from artifacts of version 3 and before)."""
    dropped = person_masks.get("lower_dropped")
    drop = str(dropped[index]) if dropped is not None and len(dropped) > index else ""
    return masks.dropped_for(np.asarray(person_masks["owned"][index], bool), drop)


def match_instances(
    body_visible: np.ndarray, instance_map: np.ndarray, instance_ids: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Assign instances to bodies, maximising total IoU.

    Args:
        body_visible: (P, H, W) bool visible silhouettes of the projected bodies.
        instance_map: (H, W) int instance ids (0 background).
        instance_ids: (K,) ids present in the map.
    Returns:
        matched (P,) int32 instance id per body (0 when unmatched), iou (P,) float32.
    """
    P, K = len(body_visible), len(instance_ids)
    matched = np.zeros(P, np.int32)
    best = np.zeros(P, np.float32)
    if P == 0 or K == 0:
        return matched, best
    inst = np.stack([instance_map == k for k in instance_ids])  # (K, H, W)
    flat_b = body_visible.reshape(P, -1).astype(np.float32)
    flat_i = inst.reshape(K, -1).astype(np.float32)
    inter = flat_b @ flat_i.T  # (P, K)
    union = flat_b.sum(1)[:, None] + flat_i.sum(1)[None] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    rows, cols = linear_sum_assignment(-iou)
    for r, c in zip(rows, cols):
        matched[r], best[r] = instance_ids[c], iou[r, c]
    return matched, best


def derive_owners(
    labelled: np.ndarray, body_owner: np.ndarray, radius: float
) -> np.ndarray:
    """Owner (person index + 1, 0 none) of every labelled pixel, from the body index pass.

    Args:
        labelled: (H, W) bool pixels with any non-background label.
        body_owner: (H, W) int, index + 1 of the body nearest the camera there, 0 none.
        radius: labelled pixels farther than this from every body stay unowned.
    """
    if not (body_owner > 0).any():
        return np.zeros_like(body_owner)
    dist, (iy, ix) = distance_transform_edt(body_owner == 0, return_indices=True)
    nearest = body_owner[iy, ix]
    return np.where(labelled & (dist <= radius), nearest, 0)


def find_repeats(vertices: list[np.ndarray], repeat_m: float) -> dict[int, tuple[int, float]]:
    """Bodies that repeat an earlier one.

    Args:
        vertices: P arrays (V, 3) of posed vertices, one topology.
        repeat_m: mean vertex distance, metres, under which two bodies are one.
    Returns:
        {index of the repeat: (index of the body it repeats, mean distance in metres)}.
    """
    repeats: dict[int, tuple[int, float]] = {}
    for j in range(len(vertices)):
        for i in range(j):
            if i in repeats:
                continue
            d = float(np.linalg.norm(vertices[j] - vertices[i], axis=1).mean())
            if d < repeat_m:
                repeats[j] = (i, d)
                break
    return repeats


@dataclass
class Ownership:
    """Who owns which pixels, for the bodies of one image (indices into those bodies)."""

    visible: np.ndarray
    """(P, H, W) bool visible silhouette of each body (the index pass)."""
    owned: np.ndarray
    """(P, H, W) bool."""
    matched: np.ndarray
    """(P,) int32 instance id per body, 0 for derived masks."""
    iou: np.ndarray
    """(P,) float32 IoU of the body's visible silhouette with its instance."""
    region: list[str]
    """Per body: "instance", "shared instance" or "derived"."""
    lost_to: dict[int, tuple[int, int]]
    """Body -> (instance id, index of the body that won it), for bodies whose best instance
    went to another."""


def assign_pixels(body_owner: np.ndarray, num_bodies: int, labelled: np.ndarray,
                  instance_map: np.ndarray | None, instance_ids: np.ndarray,
                  silhouette: Callable[[int], np.ndarray], cfg: OwnershipConfig,
                  derive_unmatched: bool = True) -> Ownership:
    """Steps 3 and 4 of the module doc.

    Args:
        body_owner: (H, W) int, index + 1 of the body nearest the camera there, 0 none.
        num_bodies: P, the bodies of ``body_owner`` (some may not show).
        labelled: (H, W) bool pixels with any non-background label.
        instance_map: (H, W) int instance ids (0 background), or None without one.
        instance_ids: (K,) ids present in the map (ignored without one).
        silhouette: body index -> (H, W) bool silhouette of that body alone (unoccluded);
            asked only for instance winners that another body may share with.
        derive_unmatched: give unmatched bodies derived masks (step 4); False when the
            instances are themselves derived (the labels' connected components): labelled
            pixels outside them then go to the nearest body that matched or shares.
    """
    H, W = body_owner.shape
    P = num_bodies
    visible = np.stack([body_owner == i + 1 for i in range(P)]) if P else np.zeros(
        (0, H, W), bool)
    own = Ownership(visible, np.zeros((P, H, W), bool), np.zeros(P, np.int32),
                    np.zeros(P, np.float32), ["derived"] * P, {})
    taken = np.zeros((H, W), bool)
    if instance_map is not None and len(instance_ids) and P:
        taken = _claim_instances(own, body_owner, instance_map, instance_ids, silhouette, cfg)
    _assign_free_pixels(own, body_owner, labelled & ~taken, cfg.assign_radius_px,
                        derive_unmatched)
    return own


def _claim_instances(own: Ownership, body_owner: np.ndarray, instance_map: np.ndarray,
                     instance_ids: np.ndarray, silhouette: Callable[[int], np.ndarray],
                     cfg: OwnershipConfig) -> np.ndarray:
    """Step 3 on ``own`` (updated in place): bodies match instances, neighbours the parser
    merged share them. Returns (H, W) bool, the pixels of every claimed instance."""
    found, found_iou = match_instances(own.visible, instance_map, instance_ids)
    winner = {}  # instance id -> index of the body that matched it
    for i in range(len(own.region)):
        if found[i] and found_iou[i] >= cfg.min_match_iou:
            own.matched[i], own.iou[i], own.region[i] = found[i], found_iou[i], "instance"
            winner[int(found[i])] = i
    inst = {int(k): instance_map == k for k in instance_ids}
    sharers = _find_sharers(own, inst, winner, silhouette, cfg)
    H, W = body_owner.shape
    taken = np.zeros((H, W), bool)
    for k, members in sharers.items():
        taken |= inst[k]
        if len(members) == 1:
            own.owned[members[0]] = inst[k]
            continue
        # Split the merged instance: each pixel to the member nearest the camera there,
        # else to the nearest member's silhouette.
        mine = np.where(np.isin(body_owner, [m + 1 for m in members]), body_owner, 0)
        split = derive_owners(inst[k], mine, radius=float(H + W))
        for m in members:
            own.owned[m] = split == m + 1
    for i in range(len(own.region)):
        if own.region[i] == "shared instance":
            own.iou[i] = _iou(own.visible[i], own.owned[i])
    return taken


def _find_sharers(own: Ownership, inst: dict[int, np.ndarray], winner: dict[int, int],
                  silhouette: Callable[[int], np.ndarray],
                  cfg: OwnershipConfig) -> dict[int, list[int]]:
    """Instance id -> the bodies that own it: its winner, then the unmatched bodies that lie
    mostly inside it and explain pixels the winner cannot (``own`` updated in place; a body
    whose best instance went to another is noted in ``lost_to``)."""
    sharers: dict[int, list[int]] = {k: [i] for k, i in winner.items()}
    visible = own.visible
    for i in range(len(own.region)):
        if own.matched[i] or not visible[i].any():
            continue
        inside = {k: int((visible[i] & m).sum()) for k, m in inst.items() if k in winner}
        if not inside:
            continue
        k = max(inside, key=inside.get)
        j = winner[k]
        if inside[k] == 0:
            continue
        if inside[k] >= cfg.share_coverage * visible[i].sum():
            # A neighbour the parser merged explains instance pixels the winner's body
            # cannot; a misplaced repeat of the winner explains almost none.
            whole = silhouette(j)
            explained = int((visible[i] & inst[k] & ~whole).sum())
            shares = explained >= cfg.share_ratio * int((whole & inst[k]).sum())
        else:
            shares = False
        if shares:
            sharers[k].append(i)
            own.matched[i], own.region[i] = k, "shared instance"
            own.region[j] = "shared instance"
        elif _iou(visible[i], inst[k]) >= cfg.min_match_iou:  # it would have matched
            own.lost_to[i] = (k, j)
    return sharers


def _assign_free_pixels(own: Ownership, body_owner: np.ndarray, free: np.ndarray,
                        radius: float, derive_unmatched: bool) -> None:
    """Step 4 on ``own`` (updated in place): the labelled pixels ``free`` (H, W) bool of no
    claimed instance go to the unmatched bodies (derived masks), or, without
    ``derive_unmatched``, to the nearest body that matched or shares."""
    P = len(own.region)
    if derive_unmatched:
        derived = derive_owners(free, body_owner, radius)
        for i in range(P):
            if own.region[i] == "derived":
                own.owned[i] = derived == i + 1
    else:  # what no body matched goes to the nearest body that matched
        holders = [i for i in range(P) if own.region[i] != "derived"]
        derived = derive_owners(free, np.where(np.isin(body_owner, [i + 1 for i in holders]),
                                               body_owner, 0), radius)
        for i in holders:
            own.owned[i] |= derived == i + 1


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = int((a | b).sum())
    return float((a & b).sum()) / union if union else 0.0


def instances_or_regions(instances: dict | None,
                         labelled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The image's instance map and its ids, or without one (``instances["present"]`` false,
    or no artifact) each connected labelled region as an instance (merged where people touch).

    Args:
        instances: the ``instances`` artifact (``stages.cloth_segmentation``), or None.
        labelled: (H, W) bool pixels with any non-background label.
    Returns:
        (H, W) int instance map (0 background), (K,) ids.
    """
    if instances is not None and bool(instances["present"]):
        return np.asarray(instances["instance_map"]), np.asarray(instances["ids"])
    regions, count = label(labelled, structure=np.ones((3, 3), bool))
    return regions, np.arange(1, count + 1, dtype=np.int32)


def left_out_reasons(own: Ownership, labelled: np.ndarray, instance_map_given: bool,
                     names: list[str], cfg: OwnershipConfig) -> list[str | None]:
    """Step 5 of the module doc: why each body of ``own`` is left out, None for one kept.

    Args:
        own: the bodies' ownership (``assign_pixels``).
        labelled: (H, W) bool pixels with any non-background label.
        instance_map_given: the image came with an instance map (only then is a derived mask
            that is mostly unlabelled a spectator under parse noise).
        names: what each body is called in a reason ("person 3").
    """
    reasons: list[str | None] = []
    for c in range(len(own.region)):
        count = int((own.owned[c] & labelled).sum())
        share = count / max(int(own.visible[c].sum()), 1)
        noise = own.region[c] == "derived" and instance_map_given and share < cfg.min_derived_share
        if count >= cfg.min_person_pixels and not noise:
            reasons.append(None)
        elif c in own.lost_to:
            inst, winner = own.lost_to[c]
            reasons.append(f"its instance {inst} went to {names[winner]}")
        elif count >= cfg.min_person_pixels:
            reasons.append(f"no instance under it, and labels cover only {share:.0%} of its "
                           f"silhouette (at least {cfg.min_derived_share:.0%} are needed)")
        elif count:
            reasons.append(f"no labelled pixels under it (only {count}; at least "
                           f"{cfg.min_person_pixels} are needed)")
        else:
            reasons.append("no labelled pixels under it")
    return reasons


def run(inputs: dict[str, Any], cfg: PersonMasksConfig) -> dict[str, Any]:
    from smplicit.render.render import render_index
    from smplicit.render.scene import RenderMesh

    bodies = inputs["estimated_bodies"]
    masks = GarmentMasks.from_npz(inputs["garment_masks"])
    instances = inputs["instances"]
    H, W = masks.background.shape
    camera = image_camera(bodies, (W, H))
    body, people = person_bodies(bodies, cfg.body)
    vertices = [p.posed.vertices[0].numpy() for p in people]
    left_out: dict[int, str] = {}  # person id -> reason
    for j, (i, d) in find_repeats(vertices, cfg.repeat_mm / 1000.0).items():
        left_out[people[j].id] = (f"repeat of person {people[i].id} (bodies {d * 1000:.0f} mm "
                                  "apart on average)")
    candidates = [k for k, p in enumerate(people) if p.id not in left_out]
    if candidates:
        faces = body.faces.numpy()
        meshes = [RenderMesh(f"person{people[k].id}", vertices[k], faces) for k in candidates]
        body_owner = render_index(meshes, camera).mesh_index + 1  # (H, W), 0 = none
    else:
        body_owner = np.zeros((H, W), np.int32)
    labelled = ~masks.background

    @functools.cache
    def silhouette(c: int) -> np.ndarray:
        return render_index([meshes[c]], camera).mesh_index >= 0

    instance_map, instance_ids = instances_or_regions(instances, labelled)
    own = assign_pixels(body_owner, len(candidates), labelled, instance_map, instance_ids,
                        silhouette, cfg.ownership, derive_unmatched=bool(instances["present"]))
    names = [f"person {people[k].id}" for k in candidates]
    verdicts = left_out_reasons(own, labelled, bool(instances["present"]), names, cfg.ownership)
    kept = [c for c, reason in enumerate(verdicts) if reason is None]
    for c, reason in enumerate(verdicts):
        if reason is not None:
            left_out[people[candidates[c]].id] = reason
    for pid, reason in left_out.items():
        log.info("person %d left out: %s", pid, reason)
    owned, body_visible = own.owned[kept], own.visible[kept]
    ids = [people[candidates[c]].id for c in kept]
    dropped = [lower_drop(masks, owned[i], cfg.lower_share) for i in range(len(kept))]
    for pid, drop, mine in zip(ids, dropped, owned, strict=True):
        if drop:
            src, dst = drop.split("->")
            log.info("person %d: %d %s pixels not fitted, unknown for the %s (under "
                     "lower_share %.2f of its %d pixels)", pid,
                     int((masks.mask(src) & mine).sum()), src, dst, cfg.lower_share,
                     int((masks.mask(dst) & mine).sum()))
    preview = np.zeros((H, W, 3), np.uint8)
    palette = np.array([[230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48],
                        [145, 30, 180], [70, 240, 240], [240, 50, 230], [210, 245, 60]])
    for i in range(len(kept)):
        preview[owned[i]] = palette[i % len(palette)]
        preview[body_visible[i] & ~owned[i]] = palette[i % len(palette)] // 3
    preview[np.isin(body_owner, [c + 1 for c in range(len(candidates)) if c not in kept])] = 90
    order = [pid for pid in (p.id for p in people) if pid in left_out]
    return {
        "person_masks": {
            "ids": np.array(ids, np.int32),
            "owned": owned,
            "body_visible": body_visible,
            "matched_instance": own.matched[kept].astype(np.int32),
            "match_iou": own.iou[kept].astype(np.float32),
            "region": np.array([own.region[c] for c in kept], dtype=np.str_),
            "lower_dropped": np.array(dropped, dtype=np.str_),
            "left_out_ids": np.array(order, np.int32),
            "left_out_reasons": np.array([left_out[pid] for pid in order], dtype=np.str_),
        },
        "person_masks_preview": preview,
    }


STAGE = Stage(
    name="person_masks", version="4",  # 3: the rules in OwnershipConfig; 4: lower_dropped
    inputs=("estimated_bodies", "garment_masks", "instances"),
    outputs={"person_masks": "npz"},
    debug_outputs={"person_masks_preview": "png"},
    config_cls=PersonMasksConfig, run=run,
    description="match bodies to instances (or derive instances) and give each person its pixels",
)
