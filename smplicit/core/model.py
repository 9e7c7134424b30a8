"""The user-facing SMPLicit model: one decoder per garment cluster on a body model.

    model = SMPLicit()                                   # open weights shipped in the repo
    z = model.prototype("t-shirt")                       # GarmentCode
    out = model.reconstruct([z, model.prototype("long-pants")], shape, pose, transl)
    d = model.forward("upper", z_cut, z_style, points, shape)   # differentiable UDF

Weights are ``smplicit/weights/<cluster>.pt`` (format ``smplicit-cluster-weights/1``: plain
tensors and JSON, loaded with ``torch.load(weights_only=True)``, so a weights file cannot run
code).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from smplicit.body import BodyModel, BodyOutput, build_body_model
from smplicit.core.clusters import CLUSTERS, ClusterSpec, cluster_box, get_spec
from smplicit.core.network import UDF_CUTOFF, UDF_UNITS_PER_METRE, GarmentDecoder
from smplicit.core.precision import resolve_dtype
from smplicit.core.udf_eval import FoldedDecoder
from smplicit.geometry.layers import vertex_normals

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
WEIGHTS_FORMAT = "smplicit-cluster-weights/1"
BAND_COARSE = 16
"""Cells per axis of the narrow band's first, dense level (``meshing.UDFMeshing.coarse``).
The last level's surface tracking recovers all surface connected to what the coarser levels
find, so a sparse start suffices: ``bench_mesh_garments.py --compare-band`` checks it."""


@dataclass
class GarmentCode:
    """A garment: its cluster and latent code. z_cut (n_z_cut,) or None, z_style (n_z_style,)."""

    cluster: str
    z_cut: torch.Tensor | None
    z_style: torch.Tensor
    name: str = ""


@dataclass
class GarmentMesh:
    """A meshed garment. vertices (V, 3) float32 metres, faces (F, 3) int64."""

    cluster: str
    name: str
    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class CanonicalMeshing:
    """How ``SMPLicit.mesh_canonical`` meshes a garment, beyond its grid."""

    iso_mm: float | None = None
    """The level meshed, mm; None = ``SMPLicit.mesh_iso_mm`` of the cluster and grid."""
    project: bool | None = None
    """Move the vertices of the marching-cubes shell onto the learned surface
    (``project_shell``); None = the model's ``project_meshes``."""
    min_component_ratio: float = 0.05
    """Components with fewer faces than this share of the largest one's are dropped (0 keeps
    every floater)."""
    drop_sheets: bool = True
    """Drop the second sheet of a closed shell (``meshing.drop_nested_sheets`` within
    ``sheet_gap``; the projection would lay it onto the first)."""
    band_dtype: str = "auto"
    """Precision of the narrow-band evaluation (``auto``, ``float32``, ``bfloat16``;
    ``smplicit.core.precision``); the projection's step length is always the float32 field's."""
    projection_grad_dtype: str = "auto"
    """Precision of the projection's backward pass (same choices)."""


@dataclass
class Reconstruction:
    """A clothed body: the posed body and one posed mesh per garment (world frame)."""

    body: BodyOutput
    garments: list[GarmentMesh]


class ClusterWeights:
    """A loaded cluster: decoder, optional cut encoder, latent statistics and prototypes."""

    def __init__(self, path: Path):
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: garment weights not found") from None
        except Exception as exc:
            raise ValueError(f"{path}: not a garment weights file ({exc})") from exc
        if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
            raise ValueError(f"{path}: not a {WEIGHTS_FORMAT} file")
        self.path = path
        self.cluster = payload["cluster"]
        self.spec: ClusterSpec = get_spec(self.cluster)
        self.decoder = GarmentDecoder(self.spec.decoder)
        self.decoder.load_state_dict(payload["decoder"], strict=True)
        self.decoder.eval()
        self.cut_encoder = None
        if payload["cut_encoder"]:
            from smplicit.core.cut_encoder import CutEncoder

            self.cut_encoder = CutEncoder(self.spec.decoder.n_z_cut)
            self.cut_encoder.load_state_dict(payload["cut_encoder"])
            self.cut_encoder.eval()
        self.latents: dict[str, torch.Tensor] = payload["latents"]
        self.prototypes: dict = json.loads(payload["prototypes"])
        self.train_config: dict = json.loads(payload.get("train_config", "{}"))
        self.vertex_indices: torch.Tensor | None = None
        """P_beta's body vertices when fixed by a file (official); None: chosen on the body."""

    @cached_property
    def start(self):
        """The cluster's start regressor (``start_regressor.ClusterStart``), or None: none
        beside the weights, or one trained for other weights."""
        from smplicit.core.start_regressor import load_start_regressor

        return load_start_regressor(self)


@dataclass(frozen=True)
class GarmentModelConfig:
    """Which garment weights a pipeline stage uses."""

    model: str = "open"
    """``open`` (our weights, any body model) or ``official`` (the official SMPLicit
    checkpoints: needs ``body.model: smpl``, ``weights_dir`` and ``clusters_dir``)."""
    weights_dir: str = ""
    """open: folder of ``<cluster>.pt`` ("" = the shipped ``smplicit/weights``); official: the
    folder of ``upperclothes.pth``, ``pants.pth``, ``skirts.pth``, ``hair.pth``, ``shoes.pth``."""
    clusters_dir: str = ""
    """official: the folder of the cluster ``.npy`` files ("" = ``weights_dir/../clusters``,
    the official repository's layout)."""

    def __post_init__(self) -> None:
        if self.model not in ("open", "official"):
            raise ValueError(f"garments.model must be 'open' or 'official', got {self.model!r}")

    def folders(self) -> tuple[Path, Path]:
        """(weights folder, official cluster-files folder) this config names, resolved."""
        weights = Path(self.weights_dir).expanduser().resolve() if self.weights_dir else WEIGHTS_DIR
        clusters = (Path(self.clusters_dir).expanduser().resolve() if self.clusters_dir
                    else weights.parent / "clusters")
        return weights, clusters

    def cache_content(self) -> dict[str, str]:
        """Content hash of every weights file (and official cluster file) this config can
        load, for the pipeline's cache keys: retrained weights under the same folder rerun
        fitting and meshing."""
        weights, clusters = self.folders()
        files = [*sorted(weights.glob("*.pt")), *sorted(weights.glob("*.pth"))]
        if self.model == "official":
            files += sorted(clusters.glob("*.npy"))
        return {f"{f.parent.name}/{f.name}": _file_sha256(f) for f in files if f.is_file()}


_SHA_CACHE: dict[tuple[str, int, int], str] = {}


def _file_sha256(path: Path) -> str:
    """sha256 of a file, remembered per (path, size, mtime) within the process (the cache
    keys of every item ask again)."""
    from smplicit.formats.fileio import sha256_file

    st = path.stat()
    key = (str(path), st.st_size, st.st_mtime_ns)
    if key not in _SHA_CACHE:
        _SHA_CACHE[key] = sha256_file(path)
    return _SHA_CACHE[key]


def project_to_surface(folded: FoldedDecoder, vertices: np.ndarray, steps: int = 2,
                       max_step: float = 0.006,
                       grad_dtype: torch.dtype = torch.float32) -> np.ndarray:
    """Move points down an unsigned distance field onto its surface.

    Each step moves a point by the field's value along its negated unit gradient (Newton on
    a distance), clipped to ``max_step`` metres so that a poorly learned region cannot throw
    a vertex far.

    Args:
        folded: a folded decoder of one garment (B = 1), float32.
        vertices: (V, 3) float32, canonical frame, metres.
        grad_dtype: of the gradient's backward pass (``FoldedDecoder.udf_grad``); the step
            length is the forward field's.
    Returns:
        (V, 3) float32.
    """
    points = torch.from_numpy(np.asarray(vertices, np.float32))[None]
    for _ in range(steps):
        dist, grad = folded.udf_grad(points, grad_dtype)
        unit = grad / grad.norm(dim=2, keepdim=True).clamp_min(1e-9)
        step = (dist / UDF_UNITS_PER_METRE).clamp(0.0, max_step)
        points = points - step[..., None] * unit
    return points[0].numpy()


def project_shell(folded: FoldedDecoder, vertices: np.ndarray, faces: np.ndarray,
                  iso_mm: float, grad_dtype: torch.dtype = torch.float32) -> np.ndarray:
    """Lay a marching-cubes shell at level ``iso_mm`` onto the learned surface.

    The shell lies ``iso_mm`` off the surface along its own normals, which point to
    increasing distance: the first step goes that far against them without evaluating the
    field, the second is one ``project_to_surface`` step (clipped at 2 iso). On the shipped
    prototypes this leaves the vertices as far from the surface, by the field, as two field
    steps (mean within 0.03 mm), at half the cost.

    vertices (V, 3) float32 and faces (F, 3) int64 of the shell, canonical frame, metres.
    Returns (V, 3) float32.
    """
    normals = vertex_normals(vertices, faces).astype(np.float32)  # (V, 3) outward
    start = np.asarray(vertices, np.float32) - iso_mm / 1000 * normals
    return project_to_surface(folded, start, steps=1, max_step=2 * iso_mm / 1000,
                              grad_dtype=grad_dtype)


def _sheet_gap(lo: torch.Tensor, hi: torch.Tensor, iso_mm: float, resolution: int) -> float:
    """The two sheets of a shell at level iso are 2 iso apart, give or take a grid cell of
    the box (lo, hi) (3,) at ``resolution``: metres."""
    return 2 * iso_mm / 1000 + float((hi - lo).max()) / resolution


def build_garment_model(body: BodyModel, cfg: GarmentModelConfig) -> SMPLicit:
    """The ``SMPLicit`` model a config names, on ``body``."""
    folder, clusters = cfg.folders()
    return SMPLicit(body, folder, official=cfg.model == "official", clusters_dir=clusters)


class SMPLicit:
    """Garment models on a body model.

    ``SMPLicit(body, weights_dir)`` loads our open weights (``<cluster>.pt``);
    ``SMPLicit(smpl_body, checkpoints_dir, official=True, clusters_dir=...)`` loads the
    official checkpoints and cluster files (``smplicit.core.official``; SMPL bodies only).
    """

    def __init__(self, body: BodyModel | None = None, weights_dir: str | Path | None = None,
                 official: bool = False, clusters_dir: str | Path | None = None,
                 project_meshes: bool = True):
        self.body = body or build_body_model()
        self.official = official
        self.project_meshes = project_meshes
        """Default of ``CanonicalMeshing.project``: move the marching-cubes shell onto the
        learned surface (docs/experiments.md has the held-out Chamfer with and without)."""
        if official:
            if not weights_dir:
                raise ValueError("official SMPLicit needs the folder of the official "
                                 "checkpoints (upperclothes.pth, ...) as weights_dir")
            if self.body.name != "smpl":
                raise ValueError("official SMPLicit checkpoints are defined on SMPL vertices: "
                                 f"use body.model=smpl (the body model is {self.body.name!r})")
        self.weights_dir = Path(weights_dir) if weights_dir else WEIGHTS_DIR
        self.clusters_dir = (Path(clusters_dir) if clusters_dir
                             else self.weights_dir.parent / "clusters")
        self._clusters: dict[str, ClusterWeights] = {}

    # -- weights ---------------------------------------------------------------------------
    def cluster(self, name: str) -> ClusterWeights:
        if name not in self._clusters:
            if self.official:
                from smplicit.core.official import OfficialClusterWeights

                get_spec(name)  # unknown names fail with the list of clusters
                self._clusters[name] = OfficialClusterWeights(
                    name, self.weights_dir, self.clusters_dir, self.body.num_vertices)
            else:
                self._clusters[name] = ClusterWeights(
                    self.weights_dir / f"{get_spec(name).name}.pt")
        return self._clusters[name]

    def use_weights(self, weights: ClusterWeights) -> None:
        """Serve ``weights`` for its cluster from now on (any file, not only
        ``<weights_dir>/<cluster>.pt``)."""
        self._clusters[weights.cluster] = weights

    def weight_files(self) -> dict[str, list[Path]]:
        """cluster -> the files its weights come from (for cache keys and provenance)."""
        if self.official:
            from smplicit.core.official import OFFICIAL_CLUSTERS

            return {c: [self.weights_dir / OFFICIAL_CLUSTERS[c].checkpoint,
                        self.clusters_dir / OFFICIAL_CLUSTERS[c].clusters_file]
                    for c in self.available()}
        return {c: [self.weights_dir / f"{c}.pt"] for c in self.available()}

    def spec(self, cluster: str) -> ClusterSpec:
        """The cluster's spec as its weights define it (official: fixed box, official level)."""
        return self.cluster(cluster).spec

    def available(self) -> list[str]:
        """Clusters with a weights file (other ``*.pt`` files in the folder are ignored)."""
        if self.official:
            from smplicit.core.official import OFFICIAL_CLUSTERS

            return sorted(c for c, o in OFFICIAL_CLUSTERS.items()
                          if (self.weights_dir / o.checkpoint).is_file())
        return sorted(p.stem for p in self.weights_dir.glob("*.pt") if p.stem in CLUSTERS)

    # -- latent tools ----------------------------------------------------------------------
    def prototype(self, name: str) -> GarmentCode:
        for cluster in self.available():
            protos = self.cluster(cluster).prototypes
            if name in protos:
                p = protos[name]
                return GarmentCode(cluster, None if p["z_cut"] is None else torch.tensor(p["z_cut"]),
                                   torch.tensor(p["z_style"]), name)
        raise KeyError(f"no prototype {name!r}; known: {self.prototype_names()}")

    def prototype_names(self) -> list[str]:
        return [n for c in self.available() for n in self.cluster(c).prototypes]

    def mean_code(self, cluster: str) -> GarmentCode:
        """The mean latent code; the zero code for weights without statistics (official)."""
        lat = self.cluster(cluster).latents
        if "z_style_mean" not in lat:
            sizes = self.spec(cluster).decoder
            return GarmentCode(cluster, torch.zeros(sizes.n_z_cut) if sizes.n_z_cut else None,
                               torch.zeros(sizes.n_z_style), "zero")
        return GarmentCode(cluster, lat.get("z_cut_mean"), lat["z_style_mean"].clone(), "mean")

    def sample(self, cluster: str, generator: torch.Generator | None = None,
               scale: float = 1.0, around: GarmentCode | None = None) -> GarmentCode:
        """A random garment: z drawn from the per-dimension latent Gaussian, ``scale`` times
        its standard deviation, centred on the latent mean or on the code ``around``."""
        lat = self.cluster(cluster).latents
        if "z_style_mean" not in lat:
            raise ValueError(f"{cluster}: these weights carry no latent statistics to sample "
                             "from (official checkpoints); give z explicitly")
        zs = (lat["z_style_mean"] if around is None else around.z_style) + scale * lat[
            "z_style_std"] * torch.randn(lat["z_style_mean"].shape, generator=generator)
        zc = None
        if "z_cut_mean" in lat:
            zc = (lat["z_cut_mean"] if around is None else around.z_cut) + scale * lat[
                "z_cut_std"] * torch.randn(lat["z_cut_mean"].shape, generator=generator)
        return GarmentCode(cluster, zc, zs, "sample")

    @staticmethod
    def interpolate(a: GarmentCode, b: GarmentCode, t: float) -> GarmentCode:
        if a.cluster != b.cluster:
            raise ValueError(f"cannot interpolate {a.cluster} with {b.cluster}")
        zc = None if a.z_cut is None else (1 - t) * a.z_cut + t * b.z_cut
        return GarmentCode(a.cluster, zc, (1 - t) * a.z_style + t * b.z_style, f"{a.name}~{b.name}")

    def pca_edit(self, code: GarmentCode, component: int, amount: float) -> GarmentCode:
        """Move z_cut along a PCA direction, ``amount`` in standard deviations."""
        lat = self.cluster(code.cluster).latents
        if code.z_cut is None or "z_cut_pca" not in lat:
            raise ValueError(f"{code.cluster} has no z_cut to edit")
        direction = lat["z_cut_pca"][component]
        std = lat["z_cut_pca_var"][component].sqrt()
        return GarmentCode(code.cluster, code.z_cut + amount * std * direction, code.z_style,
                           f"{code.name}+pc{component}({amount:+.1f})")

    # -- evaluation ------------------------------------------------------------------------
    def cluster_verts(self, cluster: str, shape: torch.Tensor) -> torch.Tensor:
        """(B, K, 3) P_beta vertices of bodies of ``shape`` (B, S) in the cluster's pose."""
        spec = self.spec(cluster)
        canon = self.body.canonical(shape, spec.canonical_pose)
        weights = self.cluster(cluster)
        idx = weights.vertex_indices
        if idx is None:
            idx = self.body.vertex_clusters(spec.encode_region, spec.num_clusters)
        return canon.vertices[:, idx]

    def folded(self, codes: list[GarmentCode], shape: torch.Tensor,
               compute_dtype: torch.dtype = torch.float32) -> FoldedDecoder:
        """Folded decoder of several garments of ONE cluster on one body (1, S);
        ``compute_dtype`` bfloat16 is for inference only (``FoldedDecoder``)."""
        cluster = codes[0].cluster
        w = self.cluster(cluster)
        verts = self.cluster_verts(cluster, shape).expand(len(codes), -1, -1)
        z_style = torch.stack([c.z_style for c in codes])
        z_cut = None if codes[0].z_cut is None else torch.stack([c.z_cut for c in codes])
        return FoldedDecoder.from_network(w.decoder, verts, z_cut, z_style,
                                          compute_dtype=compute_dtype)

    def forward(self, cluster: str, z_cut, z_style, points: torch.Tensor,
                shape: torch.Tensor) -> torch.Tensor:
        """Differentiable UDF, metres: points (B, N, 3) canonical, z (B, ·), shape (B, S)."""
        w = self.cluster(cluster)
        folded = FoldedDecoder.from_network(w.decoder, self.cluster_verts(cluster, shape),
                                            z_cut, z_style)
        return folded.udf(points) / UDF_UNITS_PER_METRE

    # -- meshing ---------------------------------------------------------------------------
    def mesh_canonical(self, code: GarmentCode, shape: torch.Tensor, resolution: int = 128,
                       opts: CanonicalMeshing = CanonicalMeshing()) -> GarmentMesh:
        """Mesh a garment in its canonical pose on the body of ``shape`` (1, S), on the
        cluster's grid at ``resolution`` (``grid_resolution``), as ``opts`` says."""
        from smplicit.core.meshing import UDFMeshing, drop_nested_sheets, mesh_udf

        band_dt = resolve_dtype(opts.band_dtype)
        grad_dt = resolve_dtype(opts.projection_grad_dtype)
        iso_mm = (opts.iso_mm if opts.iso_mm is not None
                  else self.mesh_iso_mm(code.cluster, shape, resolution))
        drop_sheets, min_component_ratio = opts.drop_sheets, opts.min_component_ratio
        resolution = self.grid_resolution(code.cluster, resolution)
        with torch.no_grad():
            folded = self.folded([code], shape)
            band = (folded if band_dt == torch.float32
                    else self.folded([code], shape, compute_dtype=band_dt))
            lo, hi = self.box(code.cluster, shape)
        iso = iso_mm / 1000 * UDF_UNITS_PER_METRE
        mesh = mesh_udf(band.udf_fn(0), lo.numpy(), hi.numpy(), UDFMeshing(
            resolution=resolution, iso=iso, coarse=BAND_COARSE, lipschitz=UDF_UNITS_PER_METRE,
            truncation=0.95 * UDF_CUTOFF, dilate=self.spec(code.cluster).band_dilate,
            min_component_ratio=0.0 if drop_sheets else min_component_ratio))
        vertices, faces = mesh.vertices, mesh.faces
        if drop_sheets:  # before the projection, which then moves half the vertices
            vertices, faces = drop_nested_sheets(vertices, faces,
                                                 _sheet_gap(lo, hi, iso_mm, resolution),
                                                 min_ratio=min_component_ratio)
        if (self.project_meshes if opts.project is None else opts.project) and len(vertices):
            vertices = project_shell(folded, vertices, faces, iso_mm, grad_dtype=grad_dt)
        return GarmentMesh(code.cluster, code.name, vertices, faces)

    def sheet_gap(self, cluster: str, shape: torch.Tensor, resolution: int) -> float:
        """Metres within which a component is a sheet of the largest (``drop_nested_sheets``)
        in ``mesh_canonical`` at its default level."""
        lo, hi = self.box(cluster, shape)
        return _sheet_gap(lo, hi, self.mesh_iso_mm(cluster, shape, resolution),
                          self.grid_resolution(cluster, resolution))

    def grid_resolution(self, cluster: str, resolution: int) -> int:
        """Cells per axis of a cluster's meshing grid when garments are meshed at
        ``resolution``: ``resolution // ClusterSpec.grid_divisor``, never under 32."""
        own = resolution // self.spec(cluster).grid_divisor
        return own if own >= 32 else resolution

    def box(self, cluster: str, shape: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sampling/meshing box (3,), (3,) of a cluster on the body of ``shape`` (1, S)."""
        spec = self.spec(cluster)
        with torch.no_grad():
            canon = self.body.canonical(shape, spec.canonical_pose).vertices[0]
        if spec.fixed_box is not None:
            return cluster_box(spec, canon, None)
        return cluster_box(spec, canon, self.body.region_mask(spec.box_region))

    def mesh_iso_mm(self, cluster: str, shape: torch.Tensor, resolution: int = 128) -> float:
        """The UDF level (mm) garments of a cluster are meshed at, on a grid of ``resolution``.

        A shell thinner than the grid falls between samples, so the level is at least about
        half the median cell size (cells are not cubic: the upper box at 128 has ~15 x 10 x
        4 mm cells, and most garment surfaces face y or z); it stays below the cut-off where
        the learned field saturates. Fitting uses the same level, so that what is fitted is
        what is meshed and rendered.
        """
        spec = self.spec(cluster)
        if spec.fixed_box is not None:  # official checkpoints: their own level, as released
            return spec.iso_mm
        lo, hi = self.box(cluster, shape)
        spacing_mm = float((hi - lo).median()) / self.grid_resolution(cluster, resolution) * 1000
        iso_mm = max(spec.iso_mm, 0.55 * spacing_mm)
        return min(iso_mm, 0.7 * UDF_CUTOFF / UDF_UNITS_PER_METRE * 1000)

    def pose_mesh(self, mesh: GarmentMesh, shape, pose, transl=None) -> GarmentMesh:
        """Move a canonical garment mesh with its body (closest-vertex skinning)."""
        if len(mesh.vertices) == 0:
            return mesh
        spec = self.spec(mesh.cluster)
        with torch.no_grad():
            src = self.body.canonical(shape, spec.canonical_pose)
            dst = self.body(shape, pose, transl)
            posed = self.body.skin_points(torch.from_numpy(mesh.vertices)[None].float(), src, dst)
        return GarmentMesh(mesh.cluster, mesh.name, posed[0].numpy(), mesh.faces)

    def reconstruct(self, garments: list[GarmentCode], shape: torch.Tensor,
                    pose: torch.Tensor | None = None, transl: torch.Tensor | None = None,
                    resolution: int = 128) -> Reconstruction:
        """Body mesh + one posed mesh per garment. The right shoe is the left one mirrored."""
        from smplicit.core.meshing import mirror_x

        B = shape.shape[0]
        pose = pose if pose is not None else torch.zeros(B, 24, 3)
        with torch.no_grad():
            body = self.body(shape, pose, transl)
        meshes = []
        for code in garments:
            canon = self.mesh_canonical(code, shape, resolution)
            meshes.append(self.pose_mesh(canon, shape, pose, transl))
            if code.cluster == "shoes" and len(canon.vertices):
                from smplicit.core.meshing import MeshResult

                right = mirror_x(MeshResult(canon.vertices, canon.faces, 0))
                meshes.append(self.pose_mesh(
                    GarmentMesh("shoes", f"{code.name}-right", right.vertices, right.faces),
                    shape, pose, transl))
        return Reconstruction(body, meshes)
