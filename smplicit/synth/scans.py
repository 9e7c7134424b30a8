"""Synthetic 3D scans of dressed people, with exact ground truth, for scan fitting.

A scan is what a multi-view scanner would see of a posed body wearing procedural garments
(``garments.py``): points drawn uniformly by area on the posed body and garment meshes, kept
where a ring of virtual cameras sees them (so skin under a garment and the waistband under a
top are gone, as in a real scan), moved by Gaussian noise, with a few holes (every point in
a few random balls dropped). Each point carries a label (``SCAN_LABELS``: 0 skin, then the
garment classes of ``smplicit.core.clusters.GARMENT_CLASSES``, 1 upper ... 6 shoes).

    scan = make_scan(body, seed=20000, upper="long", lower="skirt")
    scan.points, scan.labels            # what the fit may see
    scan.garments[0].vertices           # what only the scoring may see

Seeds: the benchmark uses seeds >= 20000 (never used for tuning); tune on seeds < 1000.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from smplicit.body import BodyModel
from smplicit.core.clusters import GARMENT_CLASSES

SCAN_LABELS: tuple[str, ...] = ("skin", *GARMENT_CLASSES)
"""Scan point labels by id: 0 skin (any bare body), 1 upper, 2 coat, 3 pants, 4 skirt,
5 hair, 6 shoes. -1 is an unlabelled point (``smplicit.scan.fit`` assigns it)."""
UPPER_KINDS = ("short", "long")
"""Upper garments of the benchmark: short sleeves (T-shirts, tops) or long sleeves."""
LOWER_KINDS = ("short", "long", "skirt")
"""Lower garments of the benchmark: short pants (shorts), long pants, or a skirt."""
SLEEVE_RANGE = {"short": (0.0, 0.6), "long": (0.75, 1.0)}
"""``UpperParams.sleeve_length`` of each upper kind (0 sleeveless .. 1 to the wrist)."""
PANTS_RANGE = {"short": (0.2, 0.45), "long": (0.75, 1.0)}
"""``PantsParams.length`` of each pants kind (hip 0 .. ankle 1)."""


@dataclass(frozen=True)
class ScanConfig:
    """How a synthetic scan is sampled."""

    surface_points: int = 120_000
    """Points drawn over all the meshes (by area) before the visibility test; about half
    stay, ~7 mm apart."""
    noise_mm: float = 1.0
    """Standard deviation of the Gaussian noise on each coordinate, millimetres."""
    holes: tuple[int, int] = (2, 5)
    """Fewest and most holes (balls whose points are all dropped)."""
    hole_radius: tuple[float, float] = (0.03, 0.07)
    """Range of the holes' radii, metres."""
    camera_rings: tuple[float, ...] = (0.3, 1.0, 1.7)
    """Heights above the lowest body point of the rings of virtual cameras, metres."""
    cameras_per_ring: int = 8
    """Cameras on each ring, evenly around the person (one more looks down from above)."""
    camera_radius: float = 2.0
    """Distance of the cameras from the person's vertical axis, metres."""


@dataclass(frozen=True, eq=False)
class ScanGarment:
    """One true garment of a synthetic scan, posed (world frame, metres)."""

    garment_class: str
    """``upper``, ``pants`` or ``skirt`` (``GARMENT_CLASSES``)."""
    cluster: str
    """The SMPLicit cluster that models it."""
    kind: str
    """The procedural kind (``t-shirt``, ``long-pants``, ...)."""
    params: dict
    """Its procedural parameters (``synth.params_dict``)."""
    vertices: np.ndarray
    """(V, 3) float32 world metres."""
    faces: np.ndarray
    """(F, 3) int64."""


@dataclass(frozen=True, eq=False)
class SyntheticScan:
    """A scan and its truth. Only ``points`` and ``labels`` may enter a fit."""

    points: np.ndarray
    """(N, 3) float32 world metres (Y up), noisy."""
    labels: np.ndarray
    """(N,) int64 ids into ``SCAN_LABELS``."""
    clean_points: np.ndarray
    """(N, 3) float32: the same points before the noise (on the true surfaces)."""
    shape: torch.Tensor
    """(1, S) the true body shape."""
    pose: torch.Tensor
    """(1, 24, 3) the true pose, axis-angle."""
    transl: torch.Tensor
    """(1, 3) metres."""
    garments: list[ScanGarment] = field(default_factory=list)
    seed: int = 0


def _garment_params(cluster: str, kind: str, rng: np.random.Generator):
    """Procedural parameters of one benchmark garment kind, the rest drawn at random."""
    from smplicit.synth.garment_params import PantsParams, SkirtParams, UpperParams

    if cluster == "upper":
        p = UpperParams.sample(rng)
        lo, hi = SLEEVE_RANGE[kind]
        return UpperParams(sleeve_length=float(rng.uniform(lo, hi)), torso_length=p.torso_length,
                           neckline_depth=p.neckline_depth, looseness=p.looseness)
    if kind == "skirt":
        return SkirtParams.sample(rng)
    lo, hi = PANTS_RANGE[kind]
    return PantsParams(length=float(rng.uniform(lo, hi)), looseness=PantsParams.sample(rng).looseness)


def _check_kinds(upper: str | None, lower: str | None) -> None:
    if upper is not None and upper not in UPPER_KINDS:
        raise ValueError(f"upper must be one of {UPPER_KINDS} or None, got {upper!r}")
    if lower is not None and lower not in LOWER_KINDS:
        raise ValueError(f"lower must be one of {LOWER_KINDS} or None, got {lower!r}")


def _cameras(vertices: np.ndarray, cfg: ScanConfig) -> np.ndarray:
    """(C, 3) camera centres around the posed body (vertices (V, 3))."""
    centre = vertices.mean(0)
    floor = vertices[:, 1].min()
    angles = 2 * np.pi * np.arange(cfg.cameras_per_ring) / cfg.cameras_per_ring
    ring = np.stack([np.sin(angles), np.zeros_like(angles), np.cos(angles)], 1)
    cams = [centre * np.array([1, 0, 1]) + cfg.camera_radius * ring + np.array([0, floor + h, 0])
            for h in cfg.camera_rings]
    cams.append(np.array([[centre[0], vertices[:, 1].max() + cfg.camera_radius, centre[2]]]))
    return np.concatenate(cams).astype(np.float32)


def visible_from(points: np.ndarray, meshes: list[tuple[np.ndarray, np.ndarray]],
                 cameras: np.ndarray, tolerance: float = 2e-3) -> np.ndarray:
    """Which points some camera sees: the first hit of the ray from the camera towards the
    point is the point itself (within ``tolerance`` metres).

    points (N, 3) on the meshes; meshes [(vertices (V, 3), faces (F, 3))] world metres;
    cameras (C, 3). Returns (N,) bool.
    """
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for v, f in meshes:
        scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(v, np.float32)),
                            o3d.core.Tensor(np.ascontiguousarray(f, np.uint32)))
    seen = np.zeros(len(points), bool)
    for cam in cameras:
        todo = np.flatnonzero(~seen)
        if len(todo) == 0:
            break
        d = points[todo] - cam
        dist = np.linalg.norm(d, axis=1)
        rays = np.concatenate([np.broadcast_to(cam, d.shape), d / dist[:, None]], 1)
        hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy()
        seen[todo] = hit >= dist - tolerance
    return seen


def _sample_meshes(meshes: list[tuple[np.ndarray, np.ndarray]], n: int,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n points over several meshes by area: (n, 3) points and (n,) index of their mesh."""
    from smplicit.geometry.surfaces import sample_surface

    areas = []
    for v, f in meshes:
        tri = v[f]
        areas.append(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]),
                                          axis=1).sum())
    counts = rng.multinomial(n, np.asarray(areas) / np.sum(areas))
    pts = [sample_surface(v, f, int(c), rng) for (v, f), c in zip(meshes, counts)]
    return np.concatenate(pts), np.repeat(np.arange(len(meshes)), counts)


def make_scan(body: BodyModel, seed: int, upper: str | None = "short",
              lower: str | None = "long", cfg: ScanConfig | None = None,
              max_tries: int = 10) -> SyntheticScan:
    """A synthetic scan: a random adult body in a random pose (``poses.sample_pose``) wearing
    an upper garment of kind ``upper`` (``UPPER_KINDS`` or None) and a lower one of kind
    ``lower`` (``LOWER_KINDS`` or None), both with their other parameters drawn at random.
    Deterministic given the seed."""
    from smplicit.body import random_shape
    from smplicit.synth.garment_params import params_dict
    from smplicit.synth.garments import garment_to_posed, make_garment
    from smplicit.synth.poses import sample_pose

    _check_kinds(upper, lower)
    cfg = cfg or ScanConfig()
    rng = np.random.default_rng(seed)
    wanted = ([("upper", "upper", upper)] if upper else []) + (
        [("skirt" if lower == "skirt" else "pants",) * 2 + (lower,)] if lower else [])
    for _ in range(max_tries):  # a generator corner case: a new body, like the training set
        shape = random_shape(rng)
        try:
            built = [(cls, make_garment(body, shape, cluster, _garment_params(cluster, kind, rng)))
                     for cls, cluster, kind in wanted]
            break
        except ValueError:
            continue
    else:
        raise RuntimeError(f"no garments built for scan seed {seed}")
    pose = sample_pose(rng)
    with torch.no_grad():
        rest_posed = body(shape, pose).vertices[0].numpy()
    transl = torch.tensor([[0.0, -float(rest_posed[:, 1].min()), 0.0]])  # feet on the floor
    with torch.no_grad():
        body_verts = body(shape, pose, transl).vertices[0].numpy()
    garments = [ScanGarment(cls, g.cluster, g.kind, params_dict(g.params),
                            garment_to_posed(body, g, shape, pose, transl), g.faces)
                for cls, g in built]

    meshes = [(body_verts, body.faces.numpy())] + [(g.vertices, g.faces) for g in garments]
    mesh_label = [0] + [SCAN_LABELS.index(g.garment_class) for g in garments]
    clean, which = _sample_meshes(meshes, cfg.surface_points, rng)
    keep = visible_from(clean, meshes, _cameras(body_verts, cfg))
    clean, which = clean[keep], which[keep]
    for _ in range(int(rng.integers(cfg.holes[0], cfg.holes[1] + 1))):
        centre = clean[rng.integers(len(clean))]
        radius = rng.uniform(*cfg.hole_radius)
        out = np.linalg.norm(clean - centre, axis=1) > radius
        clean, which = clean[out], which[out]
    noisy = clean + rng.normal(0.0, cfg.noise_mm / 1000, clean.shape)
    return SyntheticScan(noisy.astype(np.float32), np.asarray(mesh_label)[which].astype(np.int64),
                         clean.astype(np.float32), shape, pose, transl, garments, seed)


def scan_from_meshes(meshes: list[tuple[str, np.ndarray, np.ndarray]], n: int, seed: int,
                     noise_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 3) float32 and labels (n,) int64 drawn by area over labelled meshes
    [(label name in ``SCAN_LABELS``, vertices (V, 3), faces (F, 3))], all of them kept (no
    visibility test, no holes): a scan of meshes one already has, e.g. the model's own."""
    for name, _, _ in meshes:
        if name not in SCAN_LABELS:
            raise ValueError(f"scan label must be one of {SCAN_LABELS}, got {name!r}")
    rng = np.random.default_rng(seed)
    pts, which = _sample_meshes([(np.asarray(v, np.float64), np.asarray(f)) for _, v, f in meshes],
                                n, rng)
    pts = pts + rng.normal(0.0, noise_mm / 1000, pts.shape)
    labels = np.asarray([SCAN_LABELS.index(name) for name, _, _ in meshes])[which]
    return pts.astype(np.float32), labels.astype(np.int64)
