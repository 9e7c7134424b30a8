"""Score a pipeline run on synthetic scenes against their ground truth.

    python -m smplicit.evaluate_scenes --data DIR --run OUT [--samples 20000]
        [--align none|translation|similarity] [--missing-mm 100] [--json F]

``DIR`` is a native-layout folder written by ``smplicit.synth.scenes`` (its ``gt/NAME/
index.json`` rebuilds every true posed garment exactly), ``OUT`` the pipeline's output for
it (or for the same scenes in another layout, e.g. ``smplicit.synth.original_layout``).
Reported, per garment group and overall:

- silhouette IoU of the re-rendered garments against the input segmentation (the
  ``render_check`` figures of ``OUT/summary.json``);
- 3D: bidirectional mean surface distance (mm, ``metrics.chamfer_mm``) between each fitted
  posed garment (``OUT/<image>/mesh_layers/layered_meshes.npz``) and the true one it is
  matched to. Matching is by *layer group* (``GROUP_OF``: upper and coat are one group, since
  a jacket worn alone is the true slot ``upper`` but is parsed and fitted as ``coat``; pants;
  skirt; hair; shoes): within a person and group, true and fitted garments are paired to the
  smallest total distance. A true garment left without a fitted one is *missing*: listed,
  and entered in ``mean_chamfer_mm_with_missing`` at ``missing_mm`` (``MISSING_PENALTY_MM``);
  ``mean_chamfer_mm`` is over the matched garments only, and ``coverage`` is the matched
  share. A fitted garment left without a true one is listed as *extra*;
- the fitted people are compared where they are (``align="none"``: native body estimates
  share the true camera, so the frames agree), or after moving each person, body and
  garments together, onto its true body: by the mean offset of the body vertices
  (``"translation"``) or by the similarity (scale, rotation, translation) that best maps the
  fitted body's vertices onto the true ones (``"similarity"``, Umeyama; for runs whose bodies
  are not metric truth, e.g. FrankMocap input). A run posed in a camera of its own (the
  assumed camera of FrankMocap input) is first carried into the true camera's world frame,
  keeping camera coordinates (``camera_change``). Each person's alignment is reported
  (``alignment``: scale, rotation in degrees, how far it moves the body's centroid in mm,
  and how much of that is along the true camera's axis, ``depth_mm``, and across it);
- bodies: mean 3D vertex error (mm, after the alignment) and mean 2D error (pixels) of the
  body vertices, estimate and refined (``OUT/<image>/body_refinement/bodies.json``), each
  projected with the run's camera, against the true bodies projected with the true camera;
  overall and for the head, hands and feet.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smplicit.metrics import ChamferResult, chamfer_mm

__all__ = ["ALIGNMENTS", "GROUPS", "GROUP_OF", "MISSING_PENALTY_MM", "GarmentMatch",
           "ItemEvaluation", "ItemTruth", "Similarity", "TrueGarment", "TruePerson",
           "align_person", "body_errors", "camera_change", "evaluate_item", "evaluate_run",
           "icp_similarity", "items_of", "load_fitted", "load_truth", "main", "match_person",
           "run_camera", "summarise_garments", "transform_layers", "translation_onto",
           "umeyama"]

GROUP_OF: dict[str, str] = {"upper": "upper+coat", "coat": "upper+coat", "pants": "pants",
                            "skirt": "skirt", "hair": "hair", "shoes": "shoes"}
"""Garment slot or layer -> its layer group, the unit true and fitted garments are matched in."""
GROUPS: tuple[str, ...] = ("upper+coat", "pants", "skirt", "hair", "shoes")
MISSING_PENALTY_MM = 100.0
"""3D distance a missing garment enters the with-missing mean at: about the distance of a
garment fitted on the wrong part of the body, so a miss never scores better than a poor fit."""
ALIGNMENTS = ("none", "translation", "similarity")


# -- alignment --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * rotation @ x + translation`` (world frame, metres)."""

    scale: float
    rotation: np.ndarray
    """(3, 3) float64 rotation."""
    translation: np.ndarray
    """(3,) float64, metres."""

    @classmethod
    def identity(cls) -> Similarity:
        return cls(1.0, np.eye(3), np.zeros(3))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """points (N, 3) -> (N, 3) float32, mapped."""
        p = np.asarray(points, np.float64)
        return (self.scale * p @ self.rotation.T + self.translation).astype(np.float32)

    def then(self, other: Similarity) -> Similarity:
        """This map followed by ``other``."""
        return Similarity(other.scale * self.scale, other.rotation @ self.rotation,
                          other.scale * other.rotation @ self.translation + other.translation)

    def size(self, points: np.ndarray, axis: np.ndarray | None = None) -> dict[str, float]:
        """How large the map is on ``points`` (N, 3): scale, rotation angle (degrees), how far
        it moves their centroid (mm) and, given a unit ``axis`` (3,) (a camera's viewing
        direction), how much of that is along the axis (signed) and across it (mm)."""
        centroid = np.asarray(points, np.float64).mean(0)
        shift = self.apply(centroid[None])[0].astype(np.float64) - centroid
        cos = np.clip((np.trace(self.rotation) - 1.0) / 2.0, -1.0, 1.0)
        out = {"scale": float(self.scale), "rotation_deg": float(np.degrees(np.arccos(cos))),
               "translation_mm": float(np.linalg.norm(shift) * 1000.0)}
        if axis is not None:
            along = float(shift @ axis)
            out["depth_mm"] = along * 1000.0
            out["across_mm"] = float(np.linalg.norm(shift - along * axis) * 1000.0)
        return out


def camera_change(source, target) -> Similarity:
    """The rigid map from the world frame of camera ``source`` to that of ``target`` that
    keeps every point's camera coordinates: the frame change between a run posed in its own
    (assumed) camera and the true one, which is no error of the fit."""
    rot = target.R_array.T @ source.R_array
    return Similarity(1.0, rot, target.R_array.T @ (source.t_array - target.t_array))


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool = True) -> Similarity:
    """The similarity minimising ``sum |S(source_i) - target_i|^2`` (Umeyama 1991).

    source, target: (N, 3) corresponding points, N >= 3, not all on a line.
    """
    src, dst = np.asarray(source, np.float64), np.asarray(target, np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError(f"umeyama: expected two (N >= 3, 3) arrays of one shape, got "
                         f"{src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    u, sing, vt = np.linalg.svd(b.T @ a / len(src))  # cross-covariance target x source
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:  # a reflection fits better: take the rotation
        d[2] = -1.0
    rot = u @ np.diag(d) @ vt
    var = (a ** 2).sum() / len(src)
    scale = float((sing * d).sum() / var) if with_scale else 1.0
    return Similarity(scale, rot, mu_d - scale * rot @ mu_s)


def translation_onto(source: np.ndarray, target: np.ndarray) -> Similarity:
    """The translation by ``mean(target) - mean(source)``; (N, 3) and (M, 3) points."""
    shift = np.asarray(target, np.float64).mean(0) - np.asarray(source, np.float64).mean(0)
    return Similarity(1.0, np.eye(3), shift)


def icp_similarity(source: np.ndarray, target: np.ndarray, iterations: int = 40) -> Similarity:
    """A similarity mapping point cloud ``source`` (N, 3) onto ``target`` (M, 3) without
    correspondences: centroids and RMS radii first, then closest-point Umeyama steps."""
    from scipy.spatial import cKDTree

    src, dst = np.asarray(source, np.float64), np.asarray(target, np.float64)
    radius = lambda p: np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean())
    scale = radius(dst) / max(radius(src), 1e-9)
    sim = Similarity(scale, np.eye(3), dst.mean(0) - scale * src.mean(0))
    tree = cKDTree(dst)
    for _ in range(iterations):
        _, nearest = tree.query(sim.apply(src))
        sim = umeyama(src, dst[nearest])
    return sim


def align_person(fitted: dict, true_body: np.ndarray, true_points: np.ndarray,
                 mode: str) -> Similarity:
    """The map putting one fitted person onto its truth.

    fitted: the person's layers {layer: (vertices (V, 3), faces)}, with ``body``.
    true_body: (V', 3) the true body's vertices; true_points: (P, 3) true body and garment
    vertices, for the correspondence-free fallback when V != V' (another body model).
    mode: one of ``ALIGNMENTS``.
    """
    if mode not in ALIGNMENTS:
        raise ValueError(f"alignment must be one of {ALIGNMENTS}, got {mode!r}")
    body = fitted["body"][0]
    if mode == "none":
        return Similarity.identity()
    if mode == "translation":
        return translation_onto(body, true_body)
    if len(body) == len(true_body):
        return umeyama(body, true_body)
    points = np.concatenate([v for v, f in fitted.values() if len(f)])
    return icp_similarity(points[:: max(1, len(points) // 20000)],
                          true_points[:: max(1, len(true_points) // 20000)])


# -- truth and fit ----------------------------------------------------------------------------


@dataclass(frozen=True)
class TrueGarment:
    """One true posed garment of a scene."""

    slot: str
    cluster: str
    vertices: np.ndarray
    """(V, 3) float32, world frame of the true camera, metres."""
    faces: np.ndarray
    """(F, 3) int."""

    @property
    def group(self) -> str:
        return GROUP_OF[self.slot]


@dataclass
class TruePerson:
    id: int
    body_vertices: np.ndarray
    """(V, 3) float32 posed true body, world frame."""
    garments: list[TrueGarment]


@dataclass
class ItemTruth:
    """Everything true about one image."""

    item: str
    camera: object
    """The true ``Camera``."""
    body_faces: np.ndarray
    people: dict[int, TruePerson]


def load_truth(data: Path, item: str, body) -> ItemTruth:
    """The true camera, bodies and garments of ``data/gt/<item>/index.json``."""
    import torch

    from smplicit.camera import Camera
    from smplicit.synth.scenes import rebuild_gt_meshes

    path = data / "gt" / item / "index.json"
    try:
        index = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read the ground truth ({exc})") from exc
    garments = rebuild_gt_meshes(index, body)
    people = {}
    for p in index["people"]:
        t = [torch.tensor([p[k]], dtype=torch.float32) for k in ("shape", "pose", "transl")]
        with torch.no_grad():
            verts = body(*t).vertices[0].numpy().astype(np.float32)
        people[int(p["id"])] = TruePerson(int(p["id"]), verts, [
            TrueGarment(slot, cluster, np.asarray(v, np.float32), np.asarray(f))
            for slot, cluster, v, f in garments[p["id"]]])
    return ItemTruth(item, Camera.from_dict(index["camera"]), body.faces.numpy(), people)


def load_fitted(run: Path, item: str) -> dict:
    """The run's ``Layered`` meshes of ``item`` ({} when it has none)."""
    from smplicit.fileio import read_artifact
    from smplicit.layered import layered_from_npz

    path = run / item / "mesh_layers" / "layered_meshes.npz"
    if not path.is_file():
        return {}
    return layered_from_npz(read_artifact(path, "npz"))


def run_camera(run: Path, item: str):
    """The camera the run posed ``item``'s people in (None when its bodies are missing)."""
    from smplicit.camera import image_camera

    path = run / item / "body_refinement" / "bodies.json"
    if not path.is_file():
        return None
    return image_camera(json.loads(path.read_text()))


def transform_layers(layers: dict, sim: Similarity) -> dict:
    """A person's layers {layer: (vertices, faces)} mapped by ``sim``."""
    return {name: (sim.apply(v) if len(v) else v, f) for name, (v, f) in layers.items()}


# -- matching ---------------------------------------------------------------------------------


@dataclass
class GarmentMatch:
    """A true garment and the fitted layer it is scored against."""

    person: int
    slot: str
    """The true garment's slot."""
    layer: str
    """The fitted layer (same group)."""
    chamfer: ChamferResult

    @property
    def group(self) -> str:
        return GROUP_OF[self.slot]


def match_person(person: TruePerson, layers: dict, samples: int,
                 seed: int = 0) -> tuple[list[GarmentMatch], list[str], list[str]]:
    """Pair ``person``'s true garments with its fitted layers (same frame), group by group, to
    the smallest total distance. Returns (matches, missing true slots, extra fitted layers)."""
    from scipy.optimize import linear_sum_assignment

    matches, missing, extra = [], [], []
    fitted = {la: m for la, m in layers.items() if la in GROUP_OF and len(m[1])}
    for group in GROUPS:
        trues = [g for g in person.garments if g.group == group]
        fits = [la for la in fitted if GROUP_OF[la] == group]
        table = [[chamfer_mm(fitted[la], (g.vertices, g.faces), n_samples=samples,
                             seed=seed + person.id) for la in fits] for g in trues]
        rows, cols = (linear_sum_assignment([[c.bidirectional_mean for c in r] for r in table])
                      if trues and fits else ([], []))
        for r, c in zip(rows, cols):
            matches.append(GarmentMatch(person.id, trues[r].slot, fits[c], table[r][c]))
        missing += [trues[r].slot for r in range(len(trues)) if r not in set(rows)]
        extra += [fits[c] for c in range(len(fits)) if c not in set(cols)]
    return matches, missing, extra


@dataclass
class ItemEvaluation:
    """One image of a run, scored in 3D."""

    truth: ItemTruth
    fitted: dict
    """The run's layered meshes, as the run wrote them."""
    camera: object
    """The run's camera (None when the run has no bodies for the image)."""
    transforms: dict[int, Similarity] = field(default_factory=dict)
    """person id -> the map applied before scoring (fitted people only): the change from the
    run's camera frame to the true one, then the alignment."""
    alignment: dict[int, dict] = field(default_factory=dict)
    """person id -> the alignment's size (``Similarity.size``, its shift split along and
    across the true camera's axis)."""
    matches: list[GarmentMatch] = field(default_factory=list)
    missing: list[dict] = field(default_factory=list)
    extra: list[dict] = field(default_factory=list)
    body_mm: dict[int, float] = field(default_factory=dict)
    """person id -> mean 3D body vertex error after the map, mm (same vertex layout only)."""

    def aligned(self, person: int) -> dict:
        """The person's fitted layers after its map."""
        return transform_layers(self.fitted[person], self.transforms[person])


def evaluate_item(data: Path, run: Path, item: str, body, alignment: str = "none",
                  samples: int = 20000) -> ItemEvaluation:
    """Match and score one image's garments (see the module doc)."""
    truth = load_truth(data, item, body)
    out = ItemEvaluation(truth, load_fitted(run, item), run_camera(run, item))
    change = (Similarity.identity() if out.camera is None
              else camera_change(out.camera, truth.camera))
    for pid, person in truth.people.items():
        layers = out.fitted.get(pid)
        if not layers or "body" not in layers:
            out.missing += [{"item": item, "person": pid, "garment": g.slot, "group": g.group}
                            for g in person.garments]
            continue
        points = np.concatenate([person.body_vertices] + [g.vertices for g in person.garments])
        layers = transform_layers(layers, change)
        sim = align_person(layers, person.body_vertices, points, alignment)
        out.transforms[pid] = change.then(sim)
        out.alignment[pid] = sim.size(layers["body"][0], truth.camera.R_array[2])
        moved = out.aligned(pid)
        if len(moved["body"][0]) == len(person.body_vertices):
            out.body_mm[pid] = float(np.linalg.norm(
                moved["body"][0] - person.body_vertices, axis=1).mean() * 1000.0)
        matches, missing, extra = match_person(person, moved, samples)
        out.matches += matches
        out.missing += [{"item": item, "person": pid, "garment": s, "group": GROUP_OF[s]}
                        for s in missing]
        out.extra += [{"item": item, "person": pid, "layer": la, "group": GROUP_OF[la]}
                      for la in extra]
    for pid in sorted(set(out.fitted) - set(truth.people)):
        out.extra += [{"item": item, "person": pid, "layer": la, "group": GROUP_OF[la]}
                      for la in out.fitted[pid] if la in GROUP_OF]
    return out


def _mean(values) -> float | None:
    values = list(values)
    return float(np.mean(values)) if values else None


def summarise_garments(evaluations: list[ItemEvaluation],
                       missing_mm: float = MISSING_PENALTY_MM) -> dict:
    """The 3D figures over images: matched garments, missing ones at ``missing_mm``."""
    rows = [{"item": e.truth.item, "person": m.person, "garment": m.slot, "group": m.group,
             "layer": m.layer, "chamfer_mm": m.chamfer.bidirectional_mean,
             "fit_to_true_mm": m.chamfer.a_to_b_mean, "true_to_fit_mm": m.chamfer.b_to_a_mean}
            for e in evaluations for m in e.matches]
    missing = [m for e in evaluations for m in e.missing]

    def with_missing(group=None):
        got = [r["chamfer_mm"] for r in rows if group in (None, r["group"])]
        lost = [missing_mm for m in missing if group in (None, m["group"])]
        return _mean(got + lost)

    def coverage(group=None):
        got = sum(group in (None, r["group"]) for r in rows)
        total = got + sum(group in (None, m["group"]) for m in missing)
        return got / total if total else None

    present = [g for g in GROUPS if any(x["group"] == g for x in rows + missing)]
    alignment = {f"{e.truth.item}/{pid}": size for e in evaluations
                 for pid, size in e.alignment.items()}
    return {
        "mean_chamfer_mm": _mean(r["chamfer_mm"] for r in rows),
        "median_chamfer_mm": float(np.median([r["chamfer_mm"] for r in rows])) if rows else None,
        "mean_chamfer_mm_per_class": {c: _mean(r["chamfer_mm"] for r in rows if r["garment"] == c)
                                      for c in sorted({r["garment"] for r in rows})},
        "mean_chamfer_mm_per_group": {g: _mean(r["chamfer_mm"] for r in rows if r["group"] == g)
                                      for g in present},
        "mean_chamfer_mm_with_missing": with_missing(),
        "mean_chamfer_mm_with_missing_per_group": {g: with_missing(g) for g in present},
        "missing_penalty_mm": missing_mm,
        "coverage": coverage(), "coverage_per_group": {g: coverage(g) for g in present},
        "num_true_garments": len(rows) + len(missing),
        "garments": rows, "missing": missing, "extra": [x for e in evaluations for x in e.extra],
        "body_vertex_mm": _mean(v for e in evaluations for v in e.body_mm.values()),
        "alignment": alignment,
    }


BODY_REGIONS = {"all": None, "head": "head", "hands": "hands", "feet": "feet"}


def body_errors(data: Path, run: Path, body) -> dict:
    """Mean 2D vertex error (px) of the estimated and the refined bodies of a run: each
    projected with the run's camera, the true bodies with the true camera."""
    import torch

    from smplicit.camera import Camera, image_camera, project_points

    masks = {k: None if r is None else body.region_mask(r) for k, r in BODY_REGIONS.items()}
    errors: dict[str, dict[str, list[float]]] = {"estimate": {k: [] for k in masks},
                                                 "refined": {k: [] for k in masks}}

    def uv(shape, pose, transl, camera):
        t = [torch.tensor(x, dtype=torch.float32)[None] for x in (shape, pose, transl)]
        with torch.no_grad():
            return project_points(body(*t).vertices, camera)[0][0]

    for path in sorted(run.glob("*/body_refinement/bodies.json")):
        item = path.parts[-3]
        truth_path = data / "gt" / item / "index.json"
        if not truth_path.is_file():
            continue
        index = json.loads(truth_path.read_text())
        truth = {int(p["id"]): p for p in index["people"]}
        true_camera = Camera.from_dict(index["camera"])
        bodies = json.loads(path.read_text())
        camera = image_camera(bodies)
        for person in bodies["people"]:
            true = truth.get(int(person["id"]))
            if true is None:
                continue
            target = uv(true["shape"], true["pose"], true["transl"], true_camera)
            estimate = person.get("estimate", person)
            for kind, p in (("estimate", estimate), ("refined", person)):
                err = (uv(person["shape"], p["pose"], p["transl"], camera) - target).norm(dim=-1)
                for k, m in masks.items():
                    errors[kind][k].append(float((err if m is None else err[m]).mean()))
    return {kind: {k: float(np.mean(v)) if v else None for k, v in per.items()}
            for kind, per in errors.items()}


def items_of(data: Path) -> list[str]:
    """The images of a native folder that have ground truth."""
    return sorted(p.parent.name for p in (data / "gt").glob("*/index.json"))


def evaluate_run(data: Path, run: Path, samples: int = 20000, alignment: str = "none",
                 missing_mm: float = MISSING_PENALTY_MM) -> dict:
    """Figures of one run (see the module doc)."""
    from smplicit.body import build_body_model

    body = build_body_model()
    summary_path = run / "summary.json"
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{summary_path}: cannot read the run's summary ({exc})") from exc
    evaluations = [evaluate_item(data, run, item, body, alignment, samples)
                   for item in items_of(data)]
    return {"mean_iou": summary.get("mean_iou"),
            "mean_iou_per_class": summary.get("mean_iou_per_class"),
            "num_garments_scored_iou": summary.get("num_garments"),
            "alignment_mode": alignment,
            **summarise_garments(evaluations, missing_mm),
            "body_2d_error_px": body_errors(data, run, body)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="native folder with gt/")
    ap.add_argument("--run", type=Path, required=True, help="the pipeline's --out folder")
    ap.add_argument("--samples", type=int, default=20000, help="surface samples per mesh")
    ap.add_argument("--align", choices=ALIGNMENTS, default="none",
                    help="move each fitted person onto its true body first")
    ap.add_argument("--missing-mm", type=float, default=MISSING_PENALTY_MM,
                    help="distance a missing garment counts for in the with-missing mean")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)
    result = evaluate_run(args.data, args.run, args.samples, args.align, args.missing_mm)
    print(f"silhouette IoU: mean {result['mean_iou']} over {result['num_garments_scored_iou']} "
          f"garments; per class {result['mean_iou_per_class']}")
    if result["garments"]:
        per = ", ".join(f"{c} {v:.1f}" for c, v in result["mean_chamfer_mm_per_group"].items()
                        if v is not None)
        print(f"3D distance to the true garments: mean {result['mean_chamfer_mm']:.1f} mm, "
              f"median {result['median_chamfer_mm']:.1f} mm over {len(result['garments'])} "
              f"matched garments ({per}); with the {len(result['missing'])} missing at "
              f"{args.missing_mm:g} mm: {result['mean_chamfer_mm_with_missing']:.1f} mm; "
              f"coverage {result['coverage']:.3f}")
    for m in result["missing"]:
        print(f"  missing: {m['item']} person {m['person']} {m['garment']}")
    bodies = result["body_2d_error_px"]
    if bodies["refined"]["all"] is not None:
        print("body vertices, mean 2D error to the true bodies (px), estimate -> refined: "
              + ", ".join(f"{k} {bodies['estimate'][k]:.2f} -> {bodies['refined'][k]:.2f}"
                          for k in BODY_REGIONS))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
