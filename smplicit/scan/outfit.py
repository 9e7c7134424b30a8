"""Steps 3-4 of ``scan.fit``: every garment's code fitted on a fitted body, and meshed.

``fit_outfit`` takes the scan points with their labels and the body, fits each garment's
code (``scan.garment``), optionally redraws assigned labels between upper and lower
garments by the fitted surfaces and refits those (``reassign``), optionally refines body
and codes together (``scan.joint``), and meshes the result posed.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from smplicit.body import BodyOutput
from smplicit.core.clusters import GARMENT_CLASSES, GARMENT_MODELS
from smplicit.core.model import CanonicalMeshing, GarmentCode, GarmentMesh, SMPLicit
from smplicit.geometry.layers import vertex_normals
from smplicit.scan.body import BodyFit, BodyObjective
from smplicit.scan.cut import cut_start
from smplicit.scan.garment import (
    GarmentCodeFit,
    GarmentOnBody,
    QuerySet,
    fit_code,
    forward_candidates,
    make_queries,
    offset_queries,
    query_centres,
    start_codes,
    trunk_constants,
)
from smplicit.scan.io import Scan
from smplicit.scan.joint import joint_fit
from smplicit.scan.pull import SurfacePull, surface_pull
from smplicit.scan.targets import GarmentPoints, SceneIndex, garment_points, scene_index
from smplicit.synth.scans import SCAN_LABELS

if TYPE_CHECKING:
    from smplicit.scan.fit import ScanFitConfig


@dataclass
class OutfitFit:
    """The garments of one scan fitted on its body (posed meshes, world frame)."""

    body: BodyFit
    """The body (moved by the joint stage when it ran)."""
    codes: dict[str, GarmentCodeFit]
    """Garment class -> its fitted code."""
    meshes: dict[str, GarmentMesh]
    """Garment class -> the codes' posed mesh."""
    points: dict[str, GarmentPoints]
    """Garment class -> its scan points, indexed."""
    labels: np.ndarray
    """(N,) labels of the fitted points as finally used (``reassign`` may change them)."""
    seconds: dict[str, float]


def posed_body(model: SMPLicit, fit: BodyFit):
    """The fitted body, posed (BodyOutput, B = 1)."""
    with torch.no_grad():
        return model.body(fit.shape, fit.pose, fit.transl)


def canonical_scan(model: SMPLicit, points: np.ndarray, fit: BodyFit, kind: str,
                   posed) -> np.ndarray:
    """Scan points (N, 3) pulled back to the canonical pose ``kind`` (closest body vertex)."""
    with torch.no_grad():
        src = model.body.canonical(fit.shape, kind)
        out = model.body.unskin_points(torch.from_numpy(points).float()[None], src, posed)
    return out[0].numpy().astype(np.float64)


def mesh_posed(model: SMPLicit, code: GarmentCode, fit: BodyFit, resolution: int) -> GarmentMesh:
    """Posed mesh of a code (both shoes as one mesh), as ``SMPLicit.reconstruct``."""
    from smplicit.core.meshing import MeshResult, mirror_x

    canon = model.mesh_canonical(code, fit.shape, resolution)
    if code.cluster == "shoes" and len(canon.vertices):
        right = mirror_x(MeshResult(canon.vertices, canon.faces, 0))
        canon = GarmentMesh("shoes", code.name, np.concatenate([canon.vertices, right.vertices]),
                            np.concatenate([canon.faces, right.faces + len(canon.vertices)]))
    return model.pose_mesh(canon, fit.shape, fit.pose, fit.transl)


@dataclass(frozen=True, eq=False)
class FittedScan:
    """A scan's points and the body fitted to them, as every garment's problem sees them."""

    points: np.ndarray
    """(N, 3) world metres."""
    normals: np.ndarray | None
    """(N, 3) or None."""
    fit: BodyFit
    posed: BodyOutput
    """The fitted body posed (``posed_body``, B = 1)."""
    scene: SceneIndex
    """Every labelled point and the body (``scene_index``)."""


class GarmentProblem:
    """The queries of one garment on the fitted body, and how to ask more of them."""

    def __init__(self, model: SMPLicit, cfg: ScanFitConfig, garment_class: str,
                 scan: FittedScan, labels: np.ndarray, canonical: np.ndarray,
                 rng: np.random.Generator):
        """labels (N,) of ``scan.points`` as this fit reads them; canonical (N, 3) the points
        pulled back to the cluster's canonical pose (``canonical_scan``)."""
        fit, points, normals = scan.fit, scan.points, scan.normals
        self.model, self.cfg, self.garment_class, self.fit = model, cfg, garment_class, fit
        self.cluster = GARMENT_MODELS[garment_class]
        self.posed, self.scene, self.rng = scan.posed, scan.scene, rng
        mine = labels == SCAN_LABELS.index(garment_class)
        self.num_points = int(mine.sum())
        self.points = garment_points(points[mine], None if normals is None else normals[mine],
                                     cfg.targets, cfg.seed)
        self.const = trunk_constants(model.cluster(self.cluster).decoder,
                                     model.cluster_verts(self.cluster, fit.shape))
        self.garment = GarmentOnBody(model, self.cluster, garment_class, fit.shape, self.const)
        g = cfg.garment
        box = tuple(b.numpy() for b in model.box(self.cluster, fit.shape))
        queries = [offset_queries(query_centres(canonical, mine, box, g.centres, rng),
                                  g.offsets, rng)]
        if g.forward_queries:
            queries.append(forward_candidates(model, self.cluster, fit.shape, scan.posed,
                                              self.points, g, rng))
        self.fixed = self.queries(np.concatenate(queries))
        self.coverage = cut_start(model, self.cluster, fit.shape, canonical[mine], cfg.coverage)
        # The garment's own points in the canonical pose, for the Chamfer pull (shoes: both
        # feet read at the left one).
        own = canonical[mine]
        if self.cluster == "shoes":
            own = np.where(own[:, :1] < 0, own * [-1.0, 1.0, 1.0], own)
        self.canonical_points = own[rng.choice(len(own), min(4000, len(own)), replace=False)]

    def queries(self, canonical: np.ndarray) -> QuerySet:
        return make_queries(canonical, self.garment, self.posed, self.points, self.scene,
                            self.cfg.targets)

    def ask(self, code: GarmentCode) -> tuple[QuerySet | None, SurfacePull | None]:
        """Queries at the vertices of a coarse mesh of ``code`` (canonical), and the
        Chamfer pull of the scan on them."""
        g = self.cfg.garment
        mesh = self.model.mesh_canonical(code, self.fit.shape, g.ask_resolution,
                                         CanonicalMeshing(project=False))
        v = mesh.vertices.astype(np.float64)
        if len(v) == 0:
            return None, None
        pull = surface_pull(self.model.cluster(self.cluster).decoder, self.const, code,
                            self.model.cluster_verts(self.cluster, self.fit.shape), v,
                            self.canonical_points, g.chamfer_vertices, self.rng)
        if self.cluster == "shoes":
            v = np.concatenate([v, v * [-1.0, 1.0, 1.0]])
        pick = self.rng.choice(len(v), min(g.ask_points, len(v)), replace=False)
        return self.queries(v[pick]), pull

    def fit_code(self, starts=None, iterations: int | None = None) -> GarmentCodeFit:
        """Fit from ``start_codes`` (and the coverage start), or from ``starts``."""
        g = self.cfg.garment
        if iterations is not None:
            g = dataclasses.replace(g, iterations=iterations, race_iterations=0)
        if starts is None:
            starts = start_codes(self.model, self.cluster, self.garment_class, g.draws, g.seed,
                                 self.coverage, g.coverage_draws)
        return fit_code(self.garment, self.fixed, self.ask, g, starts, self.uncovered_mm)

    def uncovered_mm(self, code: GarmentCode) -> float:
        """Mean distance (mm) from the garment's canonical scan points to the vertices of a
        coarse mesh of ``code`` (inf without surface)."""
        from scipy.spatial import cKDTree

        mesh = self.model.mesh_canonical(code, self.fit.shape, self.cfg.garment.ask_resolution,
                                         CanonicalMeshing(project=False))
        if len(mesh.vertices) == 0:
            return float("inf")
        d, _ = cKDTree(mesh.vertices).query(self.canonical_points, workers=1)
        return float(d.mean() * 1000)


def reassign(labels: np.ndarray, points: np.ndarray, meshes: dict[str, GarmentMesh]) -> np.ndarray:
    """Labels (N,) of points (N, 3) with the upper and lower garments' points redrawn: each
    to the garment whose fitted posed surface is nearer."""
    from smplicit.geometry.surfaces import point_to_surface_mm

    names = [c for c in ("upper", "pants", "skirt") if c in meshes and len(meshes[c].faces)]
    if len(names) < 2:
        return labels
    ids = np.array([SCAN_LABELS.index(c) for c in names])
    sel = np.flatnonzero(np.isin(labels, ids))
    dist = np.stack([point_to_surface_mm(points[sel], meshes[c].vertices, meshes[c].faces)
                     for c in names], 1)
    out = labels.copy()
    out[sel] = ids[dist.argmin(1)]
    return out


def fit_outfit(model: SMPLicit, scan: Scan, fit: BodyFit, cfg: ScanFitConfig,
               assigned: bool = False, joints: np.ndarray | None = None,
               log=None) -> OutfitFit:
    """Fit and mesh every garment with at least ``cfg.min_garment_points`` labelled points.

    scan: the points (N, 3) world metres with their labels (N,) ids (``SCAN_LABELS``,
    required) and normals or None; fit the body; assigned: the labels came from
    ``assign_labels`` (then ``reassign`` applies); joints (24, 3) or None, for the joint
    stage's body objective.
    """
    if scan.labels is None:
        raise ValueError(f"{scan.source or 'scan'}: fit_outfit needs labels (assign_labels)")
    points, labels = scan.points, scan.labels
    say = log or (lambda line: None)
    seconds: dict[str, float] = {}
    posed = posed_body(model, fit)
    body_v = posed.vertices[0].numpy()
    scene = scene_index(points, labels, body_v, vertex_normals(body_v, model.body.faces.numpy()))
    fitted = FittedScan(points, scan.normals, fit, posed, scene)
    classes = [c for c in GARMENT_CLASSES if GARMENT_MODELS[c] in model.available()
               and (labels == SCAN_LABELS.index(c)).sum() >= cfg.min_garment_points]
    canonical: dict[str, np.ndarray] = {}
    rng = np.random.default_rng(cfg.garment.seed)
    problems: dict[str, GarmentProblem] = {}
    codes: dict[str, GarmentCodeFit] = {}

    def problem(c: str, with_labels: np.ndarray) -> GarmentProblem:
        kind = model.spec(GARMENT_MODELS[c]).canonical_pose
        if kind not in canonical:
            canonical[kind] = canonical_scan(model, points, fit, kind, posed)
        return GarmentProblem(model, cfg, c, fitted, with_labels, canonical[kind], rng)

    for c in classes:
        t = time.perf_counter()
        problems[c] = problem(c, labels)
        codes[c] = problems[c].fit_code()
        seconds[f"fit {c}"] = time.perf_counter() - t
        say(f"{c}: {seconds[f'fit {c}']:.1f} s, {codes[c].loss_mm:.2f} mm from {codes[c].start}")
    meshes = {c: mesh_posed(model, f.code, fit, cfg.mesh_resolution) for c, f in codes.items()}
    if assigned and cfg.reassign:
        t = time.perf_counter()
        new = reassign(labels, points, meshes)
        for c in list(problems):
            ident = SCAN_LABELS.index(c)
            if np.array_equal(new == ident, labels == ident) or \
                    (new == ident).sum() < cfg.min_garment_points:
                continue
            problems[c] = problem(c, new)
            codes[c] = problems[c].fit_code([("refit", codes[c].code)], cfg.reassign_iterations)
            meshes[c] = mesh_posed(model, codes[c].code, fit, cfg.mesh_resolution)
        labels = new
        seconds["reassign"] = time.perf_counter() - t
    if cfg.joint.iterations > 0 and codes:
        t = time.perf_counter()
        objective = BodyObjective(model.body, points, labels, cfg.body, fit.shape, fit.pose,
                                  joints)
        order = list(codes)
        fit, new_codes = joint_fit(model, objective, fit, [
            (codes[c].code.cluster, problems[c].fixed, codes[c].code) for c in order], cfg.joint)
        for c, code in zip(order, new_codes):
            codes[c] = dataclasses.replace(codes[c], code=code)
            meshes[c] = mesh_posed(model, code, fit, cfg.mesh_resolution)
        seconds["joint"] = time.perf_counter() - t
        say(f"joint stage: {seconds['joint']:.1f} s")
    return OutfitFit(fit, codes, meshes, {c: p.points for c, p in problems.items()}, labels,
                     seconds)
