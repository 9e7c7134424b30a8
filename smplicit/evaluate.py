"""Evaluate a trained garment cluster on garments it never saw (issue 4's bars).

Held-out garments are procedural garments with seeds >= 1000 on fresh random bodies
(training uses ``make_training_set(..., seed=0)``, one stream from ``default_rng(0)``).
What is measured, per cluster:

(a) reconstruction: z alone is optimised (``train.fit_codes``, z_cut from the cut encoder,
    z_style from the latent mean) against the garment's UDF samples and, as in scan fitting,
    the true distance asked where the fit puts surface (``train.SurfaceQuery``; CLI
    ``--fixed-samples`` turns that off); the fit is meshed with
    ``SMPLicit.mesh_canonical`` and compared with the true mesh (``metrics.chamfer_mm``):
    mean bidirectional surface distance and both one-sided means, in mm;
(b) validity of random garments: z drawn by ``SMPLicit.sample`` must mesh to a non-empty
    surface whose largest connected component holds >= 90 % of the faces, measured on the
    raw marching-cubes mesh and on the mesh ``mesh_canonical`` delivers (small components
    and the second sheet of a closed shell dropped);
(c) latent directions: the mean code moved along each of the first z_cut PCA directions by
    -2..2 std; at each step the covered fraction of the body's arm and leg vertices
    (within ``cover_radius`` of the garment mesh, canonical pose) and the garment's lowest
    point (min y); whether the cluster's main measure is monotone along the first direction;
(d) timing of every part.

CLI:
    python -m smplicit.evaluate --cluster upper [--weights smplicit/weights/upper.pt] [--n 8]
        [--seed 1000] [--out runs/eval_upper] [--resolutions 128,256] [--samples 40]
        [--fixed-samples]
    python -m smplicit.evaluate --cluster all --out runs/eval_all
    python -m smplicit.evaluate --prototypes-png docs/img/prototypes_learned.png
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path

import numpy as np
import torch

from smplicit.body import BodyModel
from smplicit.clusters import CLUSTERS, ClusterSpec, get_spec
from smplicit.meshing import drop_nested_sheets, face_components, sheets_along_largest
from smplicit.metrics import chamfer_mm, point_to_surface_mm
from smplicit.model import CanonicalMeshing, ClusterWeights, GarmentCode, SMPLicit
from smplicit.network import UDF_CUTOFF, UDF_UNITS_PER_METRE
from smplicit.train import ClusterModel, SurfaceQuery, fit_codes
from smplicit.train_data import (
    PROBE_POOL,
    SHAPE_HI,
    SHAPE_LO,
    SamplingConfig,
    body_geometry,
    body_region_points,
    garment_vertices,
    probe_surface_points,
    udf_samples,
)

MIN_HELD_OUT_SEED = 1000
"""Seeds below this could collide with training streams; the CLI refuses them."""
MAIN_MEASURE = {"upper": "arms", "pants": "legs", "skirt": "min_y", "hair": "min_y"}
"""The measure the first z_cut direction is expected to move monotonically, per cluster."""
MIN_RANGE = {"arms": 0.1, "legs": 0.1, "min_y": 0.05}
"""Smallest change over the PCA steps that counts as 'this direction controls it'."""


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation of one garment cluster."""

    cluster: str = "upper"
    """Garment cluster: upper, pants, skirt, hair or shoes."""
    n_garments: int = 8
    """Held-out garments reconstructed in (a)."""
    seed: int = 1000
    """Garment i uses ``default_rng(seed + i)`` for its body shape and its parameters."""
    fit_steps: int = 300
    """Adam steps of ``fit_codes`` on z."""
    query_surface: bool = True
    """Scan fitting: the fit also asks the true garment's distance where it puts surface
    (``train.SurfaceQuery``); False fits the fixed UDF samples only."""
    resolutions: tuple[int, ...] = (128,)
    """Grid resolutions at which each fit is meshed in (a)."""
    n_samples: int = 40
    """Random codes meshed in (b)."""
    sample_resolution: int = 128
    """Grid resolution of (b) and (c)."""
    valid_fraction: float = 0.9
    """(b): the largest component must hold at least this fraction of the faces."""
    pca_steps: tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    """(c): positions along each PCA direction, in standard deviations."""
    pca_components: int = 2
    """(c): how many z_cut PCA directions are swept."""
    cover_radius: float = 0.03
    """(c): a body vertex is covered when the garment mesh is within this distance, metres."""
    chamfer_samples: int = 50_000
    """Surface samples per mesh for ``chamfer_mm``."""
    probe_fraction: float | None = None
    """Share of each held-out garment's UDF samples around other garments of the cluster on
    its body (``SamplingConfig.probe_fraction``); None: as the weights were trained."""
    probe_garments: int = 3
    """Other garments drawn on each held-out body as probe surfaces."""


# -- data ----------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class HeldOutGarment:
    """One held-out procedural garment on its body, with what fitting needs.

    shape (1, S); vertices (V, 3) float32 / faces (F, 3) int64: the surface the cluster
    learns (the left shoe for shoes), canonical pose, metres; cluster_verts (K, 3);
    points (M, 3) canonical metres; udf (M,) network units clipped at the cut-off;
    occlusion (2, R, R).
    """

    seed: int
    kind: str
    params: dict
    shape: torch.Tensor
    vertices: np.ndarray
    faces: np.ndarray
    cluster_verts: np.ndarray
    points: np.ndarray
    udf: np.ndarray
    occlusion: np.ndarray


def random_shape(rng: np.random.Generator) -> torch.Tensor:
    """(1, S) float32 shape drawn like the training bodies (moderate adult phenotypes)."""
    return torch.from_numpy(rng.uniform(SHAPE_LO, SHAPE_HI)[None]).float()


def held_out_garments(body: BodyModel, spec: ClusterSpec, n: int, seed: int,
                      sampling: SamplingConfig | None = None,
                      max_tries: int = 10, probe_garments: int = 3) -> list[HeldOutGarment]:
    """n procedural garments of a cluster, garment i from ``default_rng(seed + i)``, sampled
    like the training set (``SamplingConfig()`` by default). With
    ``sampling.probe_fraction > 0`` the probe surfaces are ``probe_garments`` more garments
    of the cluster on the same body, drawn from a stream of their own (so the garment is the
    one of a probe-free run)."""
    from smplicit.cut_encoder import OcclusionImager
    from smplicit.synth.garments import sample_garment

    imager = OcclusionImager(body, spec)
    sampling = sampling or SamplingConfig()
    out = []
    for i in range(n):
        rng = np.random.default_rng(seed + i)
        for _ in range(max_tries):  # a generator corner case: a new body, like training
            shape = random_shape(rng)
            try:
                garment = sample_garment(body, shape, spec.name, rng)
                break
            except ValueError:
                continue
        else:
            raise RuntimeError(f"{spec.name}: no garment built for seed {seed + i}")
        cverts, lo, hi = body_geometry(body, spec, shape)
        v, f = garment_vertices(garment, spec)
        body_pts = (body_region_points(body, spec, shape) if sampling.body_fraction > 0
                    else None)
        probes = None
        if sampling.probe_fraction > 0:
            probe_rng = np.random.default_rng([seed + i, 1])
            others = []
            for _ in range(probe_garments * max_tries):  # corner cases: draw another
                if len(others) == probe_garments:
                    break
                try:
                    others.append(garment_vertices(sample_garment(body, shape, spec.name,
                                                                  probe_rng), spec))
                except ValueError:
                    continue
            probes = probe_surface_points(others or [(v, f)], PROBE_POOL, probe_rng)
        pts, d = udf_samples(v, f, lo, hi, sampling, rng, body_points=body_pts,
                             probe_points=probes)
        out.append(HeldOutGarment(seed + i, garment.kind, _plain(asdict(garment.params)), shape,
                                  v, f, cverts, pts, d, imager(garment.covered_body_vertices)))
    return out


def cluster_model(weights: ClusterWeights) -> ClusterModel:
    """The trainable form (decoder + cut encoder) of loaded weights, for ``fit_codes``."""
    model = ClusterModel(weights.cluster)
    model.decoder.load_state_dict(weights.decoder.state_dict())
    if model.cut_encoder is not None:
        if weights.cut_encoder is None:
            model.cut_encoder = None  # z_cut then starts from the latent mean
        else:
            model.cut_encoder.load_state_dict(weights.cut_encoder.state_dict())
    return model.eval()


# -- measures ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Coverage:
    """How much of the body a garment mesh covers (canonical pose of its cluster)."""

    arms: float
    """Fraction of arm vertices within the cover radius of the garment."""
    legs: float
    """Fraction of leg vertices within the cover radius."""
    min_y: float
    """Lowest point of the garment, metres (canonical frame; NaN for an empty mesh)."""


def coverage(body: BodyModel, spec: ClusterSpec, shape: torch.Tensor, vertices: np.ndarray,
             faces: np.ndarray, radius: float) -> Coverage:
    """Coverage of the body of ``shape`` (1, S) by a mesh (V, 3)/(F, 3) in the cluster's pose."""
    if len(faces) == 0:
        return Coverage(0.0, 0.0, float("nan"))
    with torch.no_grad():
        bv = body.canonical(shape, spec.canonical_pose).vertices[0].numpy()
    out = {}
    for region in ("arms", "legs"):
        d_mm = point_to_surface_mm(bv[body.region_mask(region).numpy()], vertices, faces)
        out[region] = float(np.mean(d_mm < radius * 1000))
    return Coverage(out["arms"], out["legs"], float(vertices[:, 1].min()))


def largest_component_fraction(faces: np.ndarray, n_vertices: int) -> tuple[int, float]:
    """(number of connected components, fraction of faces in the largest); faces (F, 3)."""
    if len(faces) == 0:
        return 0, 0.0
    n, face_labels = face_components(faces, n_vertices)
    return n, float(np.bincount(face_labels).max() / len(faces))


def shell_fraction(vertices: np.ndarray, faces: np.ndarray, gap: float) -> float:
    """Fraction of faces in the largest component plus the components lying along it.

    The meshed shell of a nearly closed garment (a shoe whose opening the iso level closes)
    is two nested sheets, ~2 iso apart and not connected: one surface, two components. A
    component whose median vertex lies within ``gap`` metres of the largest is counted with
    it (``meshing.sheets_along_largest``). vertices (V, 3), faces (F, 3)."""
    if len(faces) == 0:
        return 0.0
    face_labels, along = sheets_along_largest(vertices, faces, gap)
    return float(along[face_labels].mean())


def mesh_raw(model: SMPLicit, code: GarmentCode, shape: torch.Tensor,
             resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """``SMPLicit.mesh_canonical`` without its component filters: (V, 3), (F, 3).

    ``delivered_mesh(model, code.cluster, shape, resolution, v, f)`` of the result is what
    mesh_canonical returns (tests/test_model.py checks it), so one meshing serves both the
    raw validity test and the delivered mesh."""
    mesh = model.mesh_canonical(code, shape, resolution,
                                CanonicalMeshing(min_component_ratio=0.0, drop_sheets=False))
    return mesh.vertices, mesh.faces


def delivered_mesh(model: SMPLicit, cluster: str, shape: torch.Tensor, resolution: int,
                   vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The filters of ``mesh_canonical`` on a ``mesh_raw`` mesh: components under 5 % of the
    largest dropped, then the sheets nested along it."""
    return drop_nested_sheets(vertices, faces, model.sheet_gap(cluster, shape, resolution),
                              min_ratio=0.05)


# -- (a) reconstruction --------------------------------------------------------------------


@dataclass
class ReconstructionScore:
    """One held-out garment fitted by z alone and meshed at one resolution (mm)."""

    seed: int
    kind: str
    resolution: int
    chamfer_mm: float
    """Mean bidirectional surface distance, 0.5 * (pred_to_true + true_to_pred)."""
    pred_to_true_mm: float
    """Mean distance from the reconstructed surface to the true one (accuracy)."""
    true_to_pred_mm: float
    """Mean distance from the true surface to the reconstruction (completeness)."""
    udf_l1_mm: float
    """Mean |C - D| of the fitted field over the garment's UDF samples, mm."""
    faces: int
    mesh_seconds: float
    cover_true: Coverage
    """Coverage of the body by the true garment."""
    cover_pred: Coverage
    """Coverage of the body by the reconstruction."""


def surface_query(model: SMPLicit, cluster: str,
                  garments: list[HeldOutGarment]) -> SurfaceQuery:
    """The held-out garments' exact distance fields, asked in their cluster boxes."""
    boxes = [model.box(cluster, g.shape) for g in garments]

    def udf(i: int, points: np.ndarray) -> np.ndarray:
        g = garments[i]
        d = point_to_surface_mm(points, g.vertices, g.faces) / 1000 * UDF_UNITS_PER_METRE
        return np.minimum(d, UDF_CUTOFF)

    return SurfaceQuery(torch.stack([b[0] for b in boxes]), torch.stack([b[1] for b in boxes]),
                        udf)


def evaluate_reconstruction(model: SMPLicit, weights: ClusterWeights,
                            garments: list[HeldOutGarment], cfg: EvalConfig,
                            timing: dict) -> list[ReconstructionScore]:
    spec = get_spec(cfg.cluster)
    net = cluster_model(weights)
    G = len(garments)
    stack = lambda name: torch.from_numpy(np.stack([getattr(g, name) for g in garments]))
    cverts, points, udf = stack("cluster_verts"), stack("points"), stack("udf")
    lat = weights.latents
    z_style0 = lat["z_style_mean"].expand(G, -1)
    z_cut0 = lat["z_cut_mean"].expand(G, -1) if "z_cut_mean" in lat else None
    occlusion = stack("occlusion") if net.cut_encoder is not None else None
    query = surface_query(model, cfg.cluster, garments) if cfg.query_surface else None
    t0 = time.perf_counter()
    z_cut, z_style = fit_codes(net, cverts, points, udf, occlusion=occlusion,
                               steps=cfg.fit_steps, z_cut0=z_cut0, z_style0=z_style0,
                               query=query)
    timing["fit_seconds"] = time.perf_counter() - t0
    timing["fit_seconds_per_garment"] = timing["fit_seconds"] / max(G, 1)
    scores = []
    for i, g in enumerate(garments):
        zc = None if z_cut is None else z_cut[i]
        with torch.no_grad():
            pred = net.udf(cverts[i : i + 1], None if zc is None else zc[None],
                           z_style[i : i + 1], points[i : i + 1])
        l1_mm = float((pred - udf[i : i + 1]).abs().mean()) / UDF_UNITS_PER_METRE * 1000
        code = GarmentCode(cfg.cluster, zc, z_style[i], f"heldout-{g.seed}")
        true_cov = coverage(model.body, spec, g.shape, g.vertices, g.faces, cfg.cover_radius)
        for res in cfg.resolutions:
            t1 = time.perf_counter()
            mesh = model.mesh_canonical(code, g.shape, resolution=res)
            dt = time.perf_counter() - t1
            if len(mesh.faces):
                ch = chamfer_mm(mesh, (g.vertices, g.faces), n_samples=cfg.chamfer_samples,
                                seed=g.seed)
                ch_vals = (ch.bidirectional_mean, ch.a_to_b_mean, ch.b_to_a_mean)
            else:
                ch_vals = (math.nan,) * 3
            cov = coverage(model.body, spec, g.shape, mesh.vertices, mesh.faces,
                           cfg.cover_radius)
            scores.append(ReconstructionScore(g.seed, g.kind, res, *ch_vals, l1_mm,
                                              len(mesh.faces), dt, true_cov, cov))
    return scores


# -- (b) validity --------------------------------------------------------------------------


@dataclass
class ValidityResult:
    """Random codes from the latent Gaussian, meshed on the average body."""

    n: int
    valid_fraction: float
    """Fraction of codes giving a non-empty raw mesh whose largest component holds enough
    faces (strict: every floater counts)."""
    valid_fraction_delivered: float
    """The same on the mesh ``mesh_canonical`` delivers (``delivered_mesh``: components
    under 5 % of the largest dropped, then the second sheet of a closed shell)."""
    valid_fraction_shell: float
    """The same on the raw mesh, counting the nested sheets of one closed shell as one
    surface (``shell_fraction``, gap ``SMPLicit.sheet_gap``)."""
    empty: int
    largest_component: list[float]
    """Per code: fraction of the raw mesh's faces in its largest component (0 when empty)."""
    largest_component_delivered: list[float]
    shell_component: list[float]
    components: list[int]
    mesh_seconds_mean: float


def evaluate_validity(model: SMPLicit, cfg: EvalConfig) -> ValidityResult:
    shape = model.body.default_shape(1)
    gen = torch.Generator().manual_seed(cfg.seed)
    gap = model.sheet_gap(cfg.cluster, shape, cfg.sample_resolution)
    fractions, delivered, shells, comps, empty, seconds = [], [], [], [], 0, []
    for _ in range(cfg.n_samples):
        code = model.sample(cfg.cluster, generator=gen)
        t0 = time.perf_counter()
        v, f = mesh_raw(model, code, shape, cfg.sample_resolution)
        seconds.append(time.perf_counter() - t0)
        n_comp, frac = largest_component_fraction(f, len(v))
        v2, f2 = delivered_mesh(model, cfg.cluster, shape, cfg.sample_resolution, v, f)
        empty += len(f) == 0
        fractions.append(frac)
        delivered.append(largest_component_fraction(f2, len(v2))[1])
        shells.append(shell_fraction(v, f, gap))
        comps.append(n_comp)
    share = lambda fr: float(np.mean([x >= cfg.valid_fraction for x in fr])) if fr else math.nan
    return ValidityResult(cfg.n_samples, share(fractions), share(delivered), share(shells),
                          empty, fractions, delivered, shells, comps,
                          float(np.mean(seconds)) if seconds else math.nan)


# -- (c) latent directions -----------------------------------------------------------------


@dataclass
class DirectionSweep:
    """The mean code moved along one z_cut PCA direction."""

    component: int
    std: float
    """Standard deviation of z_cut along the direction (training set)."""
    steps: list[float]
    arms: list[float]
    legs: list[float]
    min_y: list[float]
    faces: list[int]
    controls: list[str]
    """Measures this direction moves clearly and consistently (|Spearman| >= 0.85, i.e. at
    most one adjacent swap over 5 steps, and a range >= 0.1 for a fraction, >= 5 cm for
    min_y)."""
    main_measure: str = ""
    main_monotone: bool | None = None
    """Whether the cluster's main measure (``MAIN_MEASURE``) is monotone, 1 % / 5 mm slack
    (a flat measure counts as monotone: read it with ``main_range``)."""
    main_range: float | None = None
    """max - min of the main measure over the steps."""
    main_passes: bool | None = None
    """Monotone and moving: a range >= 0.1 (fractions) or >= 5 cm (min y)."""


def _spearman(x: list[float], y: list[float]) -> float:
    from scipy.stats import spearmanr

    y = np.asarray(y, float)
    if not np.all(np.isfinite(y)) or np.ptp(y) == 0:
        return 0.0
    return float(spearmanr(x, y).statistic)


def _monotone(values: list[float], slack: float) -> bool:
    d = np.diff(np.asarray(values, float))
    return bool(np.all(np.isfinite(d)) and (np.all(d >= -slack) or np.all(d <= slack)))


def evaluate_directions(model: SMPLicit, cfg: EvalConfig) -> list[DirectionSweep]:
    lat = model.cluster(cfg.cluster).latents
    if "z_cut_pca" not in lat:
        return []
    spec = get_spec(cfg.cluster)
    shape = model.body.default_shape(1)
    base = model.mean_code(cfg.cluster)
    sweeps = []
    n_comp = min(cfg.pca_components, lat["z_cut_pca"].shape[0])
    for c in range(n_comp):
        rows = {"arms": [], "legs": [], "min_y": [], "faces": []}
        for a in cfg.pca_steps:
            v, f = mesh_raw(model, model.pca_edit(base, c, a), shape, cfg.sample_resolution)
            v, f = delivered_mesh(model, cfg.cluster, shape, cfg.sample_resolution, v, f)
            cov = coverage(model.body, spec, shape, v, f, cfg.cover_radius)
            for k in ("arms", "legs", "min_y"):
                rows[k].append(getattr(cov, k))
            rows["faces"].append(len(f))
        steps = list(cfg.pca_steps)
        spread = {k: float(np.nanmax(rows[k]) - np.nanmin(rows[k])) if np.isfinite(
            rows[k]).any() else 0.0 for k in MIN_RANGE}
        controls = [k for k in MIN_RANGE if abs(_spearman(steps, rows[k])) >= 0.85
                    and spread[k] >= MIN_RANGE[k]]
        sweep = DirectionSweep(c, float(lat["z_cut_pca_var"][c].sqrt()), steps, rows["arms"],
                               rows["legs"], rows["min_y"], rows["faces"], controls)
        main = MAIN_MEASURE.get(cfg.cluster)
        if main:
            sweep.main_measure = main
            sweep.main_monotone = _monotone(rows[main], 0.005 if main == "min_y" else 0.01)
            sweep.main_range = spread[main]
            sweep.main_passes = sweep.main_monotone and spread[main] >= MIN_RANGE[main]
        sweeps.append(sweep)
    return sweeps


# -- one cluster ---------------------------------------------------------------------------


@dataclass
class ClusterEvaluation:
    """Everything measured for one cluster (written to ``eval.json``)."""

    cluster: str
    weights: str
    config: dict
    reconstruction: list[ReconstructionScore]
    reconstruction_summary: dict
    validity: ValidityResult | None
    directions: list[DirectionSweep]
    timing: dict = field(default_factory=dict)


def _summary(scores: list[ReconstructionScore]) -> dict:
    out = {}
    for res in sorted({s.resolution for s in scores}):
        rows = [s for s in scores if s.resolution == res]
        mean = lambda k, rows=rows: float(np.nanmean([getattr(s, k) for s in rows]))
        out[str(res)] = {"n": len(rows), "chamfer_mm": mean("chamfer_mm"),
                         "chamfer_mm_median": float(np.nanmedian([s.chamfer_mm for s in rows])),
                         "chamfer_mm_max": float(np.nanmax([s.chamfer_mm for s in rows])),
                         "pred_to_true_mm": mean("pred_to_true_mm"),
                         "true_to_pred_mm": mean("true_to_pred_mm"),
                         "udf_l1_mm": mean("udf_l1_mm"),
                         "empty": sum(s.faces == 0 for s in rows),
                         "mesh_seconds": mean("mesh_seconds")}
    return out


def evaluate_cluster(cfg: EvalConfig, weights_path: Path | None = None,
                     model: SMPLicit | None = None, log=print) -> ClusterEvaluation:
    """Run (a)-(d) for one cluster; ``weights_path`` defaults to the shipped weights."""
    model = model or SMPLicit()
    if weights_path is not None:  # any file, not only <weights_dir>/<cluster>.pt
        model._clusters[cfg.cluster] = ClusterWeights(Path(weights_path))
    weights = model.cluster(cfg.cluster)
    if weights.cluster != cfg.cluster:
        raise ValueError(f"{weights.path}: holds cluster {weights.cluster!r}, not {cfg.cluster!r}")
    spec = get_spec(cfg.cluster)
    timing: dict = {}
    t_all = time.perf_counter()
    t0 = time.perf_counter()
    # The garments are sampled like the weights' training set (body_fraction included).
    probe = cfg.probe_fraction
    if probe is None:
        probe = weights.train_config.get("probe_fraction", 0.0)
    sampling = SamplingConfig(body_fraction=weights.train_config.get("body_fraction", 0.0),
                              probe_fraction=probe)
    garments = held_out_garments(model.body, spec, cfg.n_garments, cfg.seed, sampling,
                                 probe_garments=cfg.probe_garments)
    timing["data_seconds"] = time.perf_counter() - t0
    log(f"{cfg.cluster}: {len(garments)} held-out garments ({timing['data_seconds']:.0f} s), "
        f"fitting z ({cfg.fit_steps} steps)")
    t0 = time.perf_counter()
    scores = evaluate_reconstruction(model, weights, garments, cfg, timing)
    timing["reconstruction_seconds"] = time.perf_counter() - t0
    log(f"{cfg.cluster}: reconstruction done ({timing['reconstruction_seconds']:.0f} s)")
    validity = None
    if cfg.n_samples > 0:
        t0 = time.perf_counter()
        validity = evaluate_validity(model, cfg)
        timing["validity_seconds"] = time.perf_counter() - t0
        log(f"{cfg.cluster}: validity done ({timing['validity_seconds']:.0f} s)")
    t0 = time.perf_counter()
    directions = evaluate_directions(model, cfg) if cfg.pca_components > 0 else []
    timing["directions_seconds"] = time.perf_counter() - t0
    timing["total_seconds"] = time.perf_counter() - t_all
    return ClusterEvaluation(cfg.cluster, str(weights.path), _plain(asdict(cfg)), scores,
                             _summary(scores), validity, directions, timing)


# -- report --------------------------------------------------------------------------------


def format_table(results: list[ClusterEvaluation]) -> str:
    lines = []
    for r in results:
        main = MAIN_MEASURE.get(r.cluster, "min_y")
        lines.append(f"== {r.cluster}  ({r.weights})")
        lines.append(f"{'seed':>6} {'kind':<14} {'res':>4} {'chamfer':>8} {'pred>true':>9} "
                     f"{'true>pred':>9} {'udf L1':>7} {'faces':>7} {main + ' t/p':>13}")
        for s in r.reconstruction:
            lines.append(f"{s.seed:>6} {s.kind:<14} {s.resolution:>4} {s.chamfer_mm:>8.2f} "
                         f"{s.pred_to_true_mm:>9.2f} {s.true_to_pred_mm:>9.2f} "
                         f"{s.udf_l1_mm:>7.2f} {s.faces:>7} "
                         f"{getattr(s.cover_true, main):>6.2f}/"
                         f"{getattr(s.cover_pred, main):<6.2f}")
        for res, m in r.reconstruction_summary.items():
            lines.append(f"  mean @{res}: chamfer {m['chamfer_mm']:.2f} mm (median "
                         f"{m['chamfer_mm_median']:.2f}, max {m['chamfer_mm_max']:.2f}), "
                         f"pred->true {m['pred_to_true_mm']:.2f}, true->pred "
                         f"{m['true_to_pred_mm']:.2f}, empty {m['empty']}")
        if r.validity is not None:
            v = r.validity
            lines.append(f"  validity: {v.valid_fraction:.0%} of {v.n} random codes valid on the "
                         f"raw mesh, {v.valid_fraction_delivered:.0%} on the delivered mesh, "
                         f"{v.valid_fraction_shell:.0%} with nested sheets as one "
                         f"({v.empty} empty; median largest component "
                         f"{np.median(v.largest_component):.2f} raw, "
                         f"{np.median(v.largest_component_delivered):.2f} delivered)")
        for d in r.directions:
            fmt = lambda xs, p=2: " ".join(f"{x:+.{p}f}" if np.isfinite(x) else "  nan"
                                           for x in xs)
            lines.append(f"  pc{d.component} (std {d.std:.3f}) steps {fmt(d.steps, 0)}")
            lines.append(f"      arms  {fmt(d.arms)}")
            lines.append(f"      legs  {fmt(d.legs)}")
            lines.append(f"      min_y {fmt(d.min_y)}")
            mono = "" if d.main_monotone is None else (
                f"; {d.main_measure}: monotone {d.main_monotone}, range {d.main_range:.2f}, "
                f"passes {d.main_passes}")
            lines.append(f"      controls: {', '.join(d.controls) or 'nothing clear'}{mono}")
        t = r.timing
        lines.append("  timing: " + ", ".join(f"{k} {v:.1f}" for k, v in t.items()))
    return "\n".join(lines)


def _plain(obj):
    """JSON-safe copy: dataclasses to dicts, tuples to lists, NaN/inf to None, numpy scalars
    to Python."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return _plain(asdict(obj))
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def write_json(path: Path, data) -> None:
    """Atomic JSON write (``name.tmp-XXXX`` in the same folder, then ``os.replace``)."""
    from smplicit.fileio import atomic_write_bytes

    atomic_write_bytes(path, json.dumps(_plain(data), indent=1).encode())


# -- prototype picture ---------------------------------------------------------------------

SKIN = (0.62, 0.42, 0.32)
GARMENT_COLOURS = {"upper": (0.05, 0.12, 0.7), "pants": (0.05, 0.35, 0.08),
                   "skirt": (0.75, 0.06, 0.06), "hair": (0.18, 0.07, 0.02),
                   "shoes": (0.9, 0.6, 0.02)}
"""Linear-RGB diffuse colours of the prototype picture."""


def render_prototypes(model: SMPLicit, path: Path, tile: int = 256, resolution: int = 128,
                      spp: int = 16, columns: int = 4, log=print) -> list[str]:
    """Render every prototype of every available cluster on the average T-posed body into
    one labelled grid PNG; returns the tile labels."""
    from PIL import Image, ImageDraw

    from smplicit.camera import Camera
    from smplicit.render import RenderMesh, render_rgb

    shape = model.body.default_shape(1)
    tiles = []
    for cluster in model.available():
        for name in model.cluster(cluster).prototypes:
            t0 = time.perf_counter()
            rec = model.reconstruct([model.prototype(name)], shape, resolution=resolution)
            body = RenderMesh("body", rec.body.vertices[0].numpy(), rec.body.faces.numpy(),
                              SKIN)
            meshes = [RenderMesh(g.name, g.vertices, g.faces, GARMENT_COLOURS[cluster])
                      for g in rec.garments if len(g.faces)]
            focus = np.concatenate([m.vertices for m in meshes]) if meshes else body.vertices
            lo, hi = focus.min(0), focus.max(0)
            centre = 0.5 * (lo + hi)
            radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.25)
            fov = 30.0
            dist = 1.15 * radius / math.tan(math.radians(fov / 2))
            view = np.array([math.sin(math.radians(25)), 0.15, math.cos(math.radians(25))])
            cam = Camera.look_at(centre + dist * view / np.linalg.norm(view), centre,
                                 fov_y_deg=fov, width=tile, height=tile)
            image = render_rgb([body, *meshes], cam, spp=spp, background=(1.0, 1.0, 1.0))
            label = f"{cluster}: {name}" + ("" if meshes else " (empty mesh)")
            tiles.append((label, image))
            log(f"  {label} ({time.perf_counter() - t0:.0f} s)")
    if not tiles:
        raise FileNotFoundError(f"no garment weights in {model.weights_dir}")
    bar = 22
    rows = math.ceil(len(tiles) / columns)
    cols = min(columns, len(tiles))
    grid = Image.new("RGB", (cols * tile, rows * (tile + bar)), (255, 255, 255))
    draw = ImageDraw.Draw(grid)
    for k, (label, image) in enumerate(tiles):
        x, y = (k % columns) * tile, (k // columns) * (tile + bar)
        grid.paste(Image.fromarray(image), (x, y + bar))
        draw.text((x + 6, y + 5), label, fill=(0, 0, 0))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".tmp-", suffix=".png", dir=path.parent)
    os.close(fd)
    grid.save(tmp, format="PNG")
    os.replace(tmp, path)
    return [label for label, _ in tiles]


# -- CLI -----------------------------------------------------------------------------------


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(x) for x in text.split(",") if x)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Evaluate trained garment clusters on held-out "
                                 "procedural garments.")
    ap.add_argument("--cluster", default=None,
                    help="upper, pants, skirt, hair, shoes, a comma list, or 'all' (available)")
    ap.add_argument("--weights", type=Path, default=None,
                    help="weights file (one cluster only); default smplicit/weights/<cluster>.pt")
    ap.add_argument("--weights-dir", type=Path, default=None, help="default smplicit/weights")
    ap.add_argument("--n", type=int, default=EvalConfig.n_garments, help="held-out garments")
    ap.add_argument("--seed", type=int, default=EvalConfig.seed)
    ap.add_argument("--fit-steps", type=int, default=EvalConfig.fit_steps)
    ap.add_argument("--resolutions", type=_ints, default=EvalConfig.resolutions,
                    help="meshing resolutions of (a), e.g. 128,256")
    ap.add_argument("--samples", type=int, default=EvalConfig.n_samples,
                    help="random codes of (b); 0 skips (b)")
    ap.add_argument("--sample-resolution", type=int, default=EvalConfig.sample_resolution)
    ap.add_argument("--pca-components", type=int, default=EvalConfig.pca_components,
                    help="z_cut directions of (c); 0 skips (c)")
    ap.add_argument("--out", type=Path, default=None, help="folder of eval.json "
                    "(default runs/eval_<cluster>)")
    ap.add_argument("--prototypes-png", type=Path, default=None,
                    help="also render every prototype of every available cluster here")
    ap.add_argument("--threads", type=int, default=None, help="torch threads")
    ap.add_argument("--probe-fraction", type=float, default=None,
                    help="share of UDF samples around other garments of the cluster "
                    "(default: as the weights were trained)")
    ap.add_argument("--fixed-samples", action="store_true",
                    help="fit z to the fixed UDF samples only (no SurfaceQuery)")
    ap.add_argument("--no-project", action="store_true",
                    help="keep the marching-cubes shell (SMPLicit(project_meshes=False))")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.cluster is None and args.prototypes_png is None:
        ap.error("give --cluster and/or --prototypes-png")
    if args.seed < MIN_HELD_OUT_SEED:
        ap.error(f"--seed must be >= {MIN_HELD_OUT_SEED} (held-out garments)")
    model = SMPLicit(weights_dir=args.weights_dir, project_meshes=not args.no_project)
    results = []
    if args.cluster is not None:
        clusters = (model.available() if args.cluster == "all"
                    else [c.strip() for c in args.cluster.split(",") if c.strip()])
        for c in clusters:
            if c not in CLUSTERS:
                ap.error(f"unknown cluster {c!r}; expected one of {', '.join(CLUSTERS)}")
        if args.weights is not None and len(clusters) != 1:
            ap.error("--weights names one file: give a single --cluster")
        if not clusters:
            ap.error(f"no weights in {model.weights_dir}")
        out = args.out or Path("runs") / f"eval_{'_'.join(clusters)}"
        for c in clusters:
            cfg = EvalConfig(cluster=c, n_garments=args.n, seed=args.seed,
                             fit_steps=args.fit_steps, resolutions=args.resolutions,
                             n_samples=args.samples, sample_resolution=args.sample_resolution,
                             pca_components=args.pca_components,
                             probe_fraction=args.probe_fraction,
                             query_surface=not args.fixed_samples)
            try:
                results.append(evaluate_cluster(cfg, args.weights, model))
            except FileNotFoundError as exc:
                ap.error(str(exc))
            write_json(out / "eval.json", {"clusters": results})
        print(format_table(results))
        print(f"wrote {out / 'eval.json'}")
    if args.prototypes_png is not None:
        labels = render_prototypes(model, args.prototypes_png)
        print(f"wrote {args.prototypes_png} ({len(labels)} prototypes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
