"""Fitting body and garments to a 3D scan: the paper's second use (SMPLicit Sec. 4.3).

    scan = load_scan("person.ply", labels="person_labels.npy")   # or an .npz with labels
    result = fit_scan(SMPLicit(), scan)
    write_scan_fit(result, Path("out/"))        # scan_fit.glb, scan_fit.json, labels.npy

Steps (each in its own module):

1. **Body** (``scan.body``): a search over turns, arm and leg starts, then the body's
   shape and pose fitted to the scan: skin points on the body's surface, clothed points
   outside it, the body close under them, optional 3D joints, priors.
2. **Labels** (``scan.assign``), only for points without one: by the fitted body (the
   part of the nearest body vertex, the distance off it); the body is then refitted
   briefly with them.
3. **Codes** (``scan.outfit``, ``scan.garment``, ``scan.targets``): per
   garment, z fitted with
   the body fixed so that the decoder's distance at scan points and around them, pulled
   back to the cluster's canonical pose, equals their distance to the garment's scan points.
   Assigned labels are then redrawn between upper and lower garments by the fitted
   surfaces, and those codes fitted again (``reassign``).
4. **Meshes**: ``SMPLicit.mesh_canonical`` then ``pose_mesh``, as ``SMPLicit.reconstruct``.
5. **Surface step** (``scan.surface``, optional, on by default): the posed vertices
   pulled onto the scan. Distances are reported from the codes' meshes and after the step.

Between steps 3 and 4 a joint stage (``scan.joint``) refines body and codes together,
the paper's "then everything jointly"; ``docs/scan_fitting.md`` has what it gains.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from smplicit.core.model import GarmentCode, GarmentMesh, SMPLicit
from smplicit.scan.assign import UNLABELLED, AssignConfig, assign_labels
from smplicit.scan.body import BodyFit, BodyFitConfig, BodyStart, fit_body, refine_body
from smplicit.scan.cut import CoverageConfig
from smplicit.scan.garment import GarmentFitConfig
from smplicit.scan.io import Scan
from smplicit.scan.joint import JointFitConfig
from smplicit.scan.outfit import OutfitFit, fit_outfit, posed_body
from smplicit.scan.surface import (
    SurfaceStepConfig,
    mesh_to_scan_mm,
    scan_to_mesh_mm,
    surface_step,
)
from smplicit.scan.targets import TargetConfig
from smplicit.synth.scans import SCAN_LABELS

RESULT_FORMAT = "smplicit-scan-fit/1"


@dataclass(frozen=True)
class ScanFitConfig:
    """Fitting a body and its garments to one scan."""

    body: BodyFitConfig = field(default_factory=BodyFitConfig)
    """The body fit (step 1)."""
    assign: AssignConfig = field(default_factory=AssignConfig)
    """The labelling rule for unlabelled points (step 2)."""
    garment: GarmentFitConfig = field(default_factory=GarmentFitConfig)
    """The code fit of each garment (step 3)."""
    targets: TargetConfig = field(default_factory=TargetConfig)
    """How the scan's distances are made (step 3)."""
    coverage: CoverageConfig = field(default_factory=CoverageConfig)
    """How the coverage start reads the body vertices a garment covers (step 3)."""
    joint: JointFitConfig = field(default_factory=JointFitConfig)
    """The joint stage of body and codes after step 3."""
    surface: SurfaceStepConfig = field(default_factory=SurfaceStepConfig)
    """The surface step (step 5)."""
    mesh_resolution: int = 128
    """Meshing grid of the garments (``SMPLicit.mesh_canonical``)."""
    max_points: int = 40_000
    """Scan points (a random subset) that enter the fit; distances use them all."""
    min_garment_points: int = 200
    """Garments with fewer labelled points are not fitted."""
    relabel_body_iterations: int = 30
    """Body refinement iterations after unlabelled points got labels (0: none)."""
    reassign: bool = True
    """With assigned labels: redraw upper/lower points by the fitted surfaces and refit."""
    reassign_iterations: int = 60
    """Iterations of that refit, from the first fit's codes."""
    seed: int = 0
    """Seed of the point subset (the steps have their own)."""


@dataclass
class GarmentResult:
    """One fitted garment. Meshes are posed (world frame)."""

    garment_class: str
    cluster: str
    code: GarmentCode
    loss_mm: float
    """Final mean |C - target| over its queries, millimetres."""
    start: str
    num_points: int
    """Scan points of the garment (in the fitted subset)."""
    num_queries: int
    model_mesh: GarmentMesh
    """The codes' mesh, posed."""
    mesh: GarmentMesh
    """The delivered mesh: after the surface step when it ran, else the codes' mesh."""
    scan_to_model_mm: float
    """Mean distance from the garment's scan points to the codes' mesh."""
    scan_to_surface_step_mm: float | None
    """The same after the surface step (None: the step is off)."""
    model_to_scan_mm: float
    """Mean distance from the codes' mesh (area samples) to the nearest garment scan point."""
    surface_step_to_scan_mm: float | None
    seconds: float


@dataclass
class ScanFitResult:
    """Everything a scan fit found."""

    body: BodyFit
    body_vertices: np.ndarray
    """(V, 3) float32 the fitted posed body."""
    body_faces: np.ndarray
    labels: np.ndarray
    """(N,) int64 labels of every input point as used (given, or assigned)."""
    labels_source: str
    """``given``, ``assigned`` or ``partly assigned``."""
    garments: list[GarmentResult]
    seconds: dict[str, float]
    config: ScanFitConfig

    def layers(self, surface_step: bool = True) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Layer name (``body``, then each garment's class) -> (vertices (V, 3) float32,
        faces (F, 3) int32): the delivered meshes, or the codes' with surface_step=False."""
        out = {"body": (self.body_vertices.astype(np.float32), self.body_faces.astype(np.int32))}
        for g in self.garments:
            m = g.mesh if surface_step else g.model_mesh
            if len(m.faces):
                out[g.garment_class] = (m.vertices.astype(np.float32), m.faces.astype(np.int32))
        return out


def _subset(n: int, k: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, k, replace=False)) if n > k else np.arange(n)


def fit_scan(model: SMPLicit, scan: Scan, cfg: ScanFitConfig | None = None,
             joints: np.ndarray | None = None, log=None) -> ScanFitResult:
    """Fit the body and every labelled garment to a scan (see the module doc).

    joints: (24, 3) world metres (NaN rows: not given) or None. log: a callable taking a
    line of progress, or None.
    """
    cfg = cfg or ScanFitConfig()
    say = log or (lambda line: None)
    t0 = time.perf_counter()
    pick = _subset(len(scan.points), cfg.max_points, cfg.seed)
    pts = scan.points[pick].astype(np.float64)
    normals = None if scan.normals is None else scan.normals[pick]
    given = None if scan.labels is None else scan.labels[pick]
    fit = fit_body(model.body, pts, given, cfg.body, joints)
    seconds = {"body": time.perf_counter() - t0}
    say(f"body: {seconds['body']:.1f} s, from {fit.start}")
    assigned = given is None or bool((given == UNLABELLED).any())
    labels = given
    if assigned:
        t = time.perf_counter()
        labels = assign_labels(pts, model.body, fit.shape, posed_body(model, fit).vertices[0].numpy(),
                               cfg.assign, given)
        if cfg.relabel_body_iterations:
            fit = refine_body(model.body, pts, labels, cfg.body, fit.shape,
                              BodyStart(fit.pose, fit.transl, fit.start), joints,
                              cfg.relabel_body_iterations)
        seconds["labels"] = time.perf_counter() - t
    outfit = fit_outfit(model, Scan(pts, labels, normals, scan.source), fit, cfg, assigned,
                        joints, say)
    seconds.update(outfit.seconds)
    all_labels = _labels_for_all(scan, pick, outfit.labels)
    garments = [_finish(scan.points[all_labels == SCAN_LABELS.index(c)], c, outfit, cfg,
                        seconds.get(f"fit {c}", 0.0)) for c in outfit.codes]
    seconds["total"] = time.perf_counter() - t0
    source = "given" if not assigned else ("assigned" if given is None else "partly assigned")
    body_v = posed_body(model, outfit.body).vertices[0].numpy()
    return ScanFitResult(outfit.body, body_v.astype(np.float32), model.body.faces.numpy(),
                         all_labels, source, garments, seconds, cfg)


def _finish(scan_points: np.ndarray, garment_class: str, outfit: OutfitFit,
            cfg: ScanFitConfig, fit_seconds: float) -> GarmentResult:
    """One garment's surface step and distances; scan_points (M, 3): all its scan points."""
    t = time.perf_counter()
    code, model_mesh, gp = (outfit.codes[garment_class], outfit.meshes[garment_class],
                            outfit.points[garment_class])
    mesh, after, after_rev = model_mesh, None, None
    if cfg.surface.enabled and len(model_mesh.faces):
        moved = surface_step(model_mesh.vertices, model_mesh.faces, gp, cfg.surface)
        mesh = GarmentMesh(model_mesh.cluster, model_mesh.name, moved, model_mesh.faces)
        after = scan_to_mesh_mm(scan_points, mesh.vertices, mesh.faces)
        after_rev = mesh_to_scan_mm(mesh.vertices, mesh.faces, gp)
    return GarmentResult(
        garment_class, code.code.cluster, code.code, code.loss_mm, code.start,
        int((outfit.labels == SCAN_LABELS.index(garment_class)).sum()), code.num_queries,
        model_mesh, mesh, scan_to_mesh_mm(scan_points, model_mesh.vertices, model_mesh.faces),
        after, mesh_to_scan_mm(model_mesh.vertices, model_mesh.faces, gp), after_rev,
        fit_seconds + time.perf_counter() - t)


def _labels_for_all(scan: Scan, pick: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Labels of every scan point: the fitted subset's, each other point its nearest's
    (given labels stay as given)."""
    if len(pick) == len(scan.points):
        return labels
    _, i = cKDTree(scan.points[pick]).query(scan.points, workers=1)
    out = labels[i]
    if scan.labels is not None:
        out = np.where(scan.labels == UNLABELLED, out, scan.labels)
    return out.astype(np.int64)


def result_json(result: ScanFitResult) -> dict:
    """The fit as plain JSON (``RESULT_FORMAT``)."""
    b = result.body
    counts = {name: int((result.labels == i).sum()) for i, name in enumerate(SCAN_LABELS)}
    counts["unlabelled"] = int((result.labels == UNLABELLED).sum())
    step = result.config.surface.enabled

    def rounded(x):
        return None if x is None or not np.isfinite(x) else round(float(x), 4)

    return {
        "format": RESULT_FORMAT,
        "body": {"shape": b.shape[0].tolist(), "pose": b.pose[0].tolist(),
                 "transl": b.transl[0].tolist(), "start": b.start, "loss": b.loss,
                 "skin_residual_mm": b.skin_residual_mm, "inside_fraction": b.inside_fraction},
        "labels": {"source": result.labels_source, "ids": list(SCAN_LABELS), "counts": counts},
        "surface_step": step,
        "garments": [{
            "class": g.garment_class, "cluster": g.cluster, "start": g.start,
            "z_cut": None if g.code.z_cut is None else g.code.z_cut.tolist(),
            "z_style": g.code.z_style.tolist(), "loss_mm": rounded(g.loss_mm),
            "num_points": g.num_points, "num_queries": g.num_queries,
            "scan_to_garment_mm": {"model": rounded(g.scan_to_model_mm),
                                   "after_surface_step": rounded(g.scan_to_surface_step_mm)},
            "garment_to_scan_mm": {"model": rounded(g.model_to_scan_mm),
                                   "after_surface_step": rounded(g.surface_step_to_scan_mm)},
            "mesh": {"vertices": len(g.mesh.vertices), "faces": len(g.mesh.faces)},
            "seconds": round(g.seconds, 2)} for g in result.garments],
        "seconds": {k: round(v, 2) for k, v in result.seconds.items()},
        "config": dataclasses.asdict(result.config),
    }


def _atomic_write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_scan_fit(result: ScanFitResult, out: Path) -> list[Path]:
    """Write ``scan_fit.glb`` (delivered layers), ``scan_fit_model.glb`` (the codes' meshes,
    when the surface step ran), ``scan_fit.json`` and ``labels.npy``, each atomically."""
    import io

    from smplicit.editing.outfit import Outfit, write_glb

    out = Path(out)
    written = []
    kinds = [("scan_fit.glb", True)] + ([("scan_fit_model.glb", False)]
                                         if result.config.surface.enabled else [])
    for name, step in kinds:
        layers = result.layers(surface_step=step)
        write_glb(Outfit(layers, {g.garment_class: g.garment_class for g in result.garments
                                  if g.garment_class in layers}), out / name)
        written.append(out / name)
    _atomic_write(out / "scan_fit.json", json.dumps(result_json(result), indent=1).encode())
    buf = io.BytesIO()
    np.save(buf, result.labels)
    _atomic_write(out / "labels.npy", buf.getvalue())
    return written + [out / "scan_fit.json", out / "labels.npy"]
