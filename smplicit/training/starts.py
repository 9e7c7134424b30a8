"""Train a cluster's start regressor (``smplicit.core.start_regressor``) on synthetic data.

Examples are made in the fit's own terms, without rendering garments: a random adult body in
a random pose (``synth.poses``), framed as the synthetic scenes frame a person; codes drawn
from the cluster's latent statistics; and each probe pixel's value from the fit's ray samples
(``fitting.build_problem``): covered where the ray's smallest |C| is below the level that is
meshed, which is when the re-rendering shows the garment there. Occlusion is simulated in
training: random discs and single probes of unknown (0).

The command is ``smplicit.cli.train_start``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import torch

from smplicit.core.start_regressor import (
    LATTICE,
    RegressorConfig,
    StartRegressor,
    camera_axis,
    latent_scale,
    probe_pixels,
    read_probes,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StartTrainConfig:
    """Data and training of one start regressor."""

    cluster: str = "upper"
    """Garment cluster."""
    bodies: int = 150
    """Random bodies (shape, pose, camera) the examples are made on."""
    codes: int = 16
    """Codes drawn per body: examples = bodies x codes."""
    code_scale: tuple[float, float] = (0.6, 1.3)
    """Codes are drawn at this range of multiples of the latent standard deviation."""
    samples_per_ray: int = 16
    """Points along each probe's ray, as the fit samples them."""
    steps: int = 1500
    """Adam steps."""
    batch: int = 256
    """Examples per step."""
    lr: float = 1e-3
    """Initial learning rate (cosine decay to 0)."""
    weight_decay: float = 1e-2
    """AdamW weight decay."""
    occlusion: float = 0.5
    """Chance that an example has one disc of probes set unknown."""
    dropout_probes: float = 0.05
    """Share of single probes set unknown."""
    validation: float = 0.1
    """Share of the bodies held out for validation."""
    seed: int = 0
    """Seed of bodies, codes and training."""
    regressor: RegressorConfig = field(default_factory=RegressorConfig)
    """Network size."""


def _single_person_camera(rng: np.random.Generator, width: int = 512, height: int = 384):
    """A camera framing one person standing at the origin, as ``synth.scenes`` frames a row."""
    from smplicit.geometry.camera import Camera

    fov = float(rng.uniform(38.0, 50.0))
    tan_v = np.tan(np.radians(fov) / 2)
    tan_h = tan_v * width / height
    distance = 1.05 * max(0.9 / 2 / tan_h, 2.0 / 2 / tan_v) + 0.5
    eye = np.array([rng.uniform(-0.4, 0.4), rng.uniform(1.0, 1.6), distance])
    return Camera.look_at(eye, (0.0, 0.85, 0.0), fov_y_deg=fov, width=width, height=height)


@dataclass
class _View:
    """One random body seen by one camera, with rays through its probes' pixels."""

    shape: torch.Tensor
    posed: object
    camera: object
    rows: np.ndarray  # (P,) probe pixels
    cols: np.ndarray
    axis: np.ndarray  # (3,) camera axis, canonical frame
    problem: object  # fitting.FitProblem: the rays through the probe pixels
    ray_pixel: np.ndarray  # (R, 2) each ray's (row, col)
    size: tuple[int, int]  # (H, W)


def random_view(model, cluster: str, rng: np.random.Generator,
                samples_per_ray: int = 16) -> _View:
    """A random adult body in a random pose, framed as ``synth.scenes`` frames a person, and
    the fit's rays (``fitting.build_problem``) through every pixel a probe lands on."""
    from smplicit.fitting import BodyDepth, FitConfig, GarmentTarget, build_problem
    from smplicit.render.render import render_index
    from smplicit.render.scene import RenderMesh
    from smplicit.synth.poses import sample_pose
    from smplicit.synth.scenes import _person_transl, _random_shape

    body = model.body
    shape = _random_shape(body, rng)
    pose = sample_pose(rng)
    transl = _person_transl(body, shape, pose, 0.0, 0.0)
    camera = _single_person_camera(rng)
    with torch.no_grad():
        posed = body(shape, pose, transl)
    index = render_index([RenderMesh("p", posed.vertices[0].numpy(), body.faces.numpy())],
                         camera)
    rows, cols, canon_pts, world = probe_pixels(model, cluster, shape, posed, camera)
    H, W = index.depth.shape
    inside = (rows >= 0) & (rows < H) & (cols >= 0) & (cols < W)
    pixels = np.zeros((H, W), bool)
    pixels[rows[inside], cols[inside]] = True
    fit = FitConfig(positive_rays=int(pixels.sum()), negative_rays=0,
                    samples_per_ray=samples_per_ray)
    target = GarmentTarget(cluster, cluster, pixels, np.zeros_like(pixels))
    problem = build_problem(model, shape, posed, target, camera,
                            BodyDepth(index.depth, index.mesh_index == 0), fit, rng)
    n_rays = int(problem.pixel.max()) + 1
    ray_pixel = np.zeros((n_rays, 2), np.int64)
    ray_pixel[problem.pixel.numpy()] = np.floor(problem.uv[:, ::-1]).astype(np.int64)
    axis = camera_axis(canon_pts, world, camera).numpy()
    return _View(shape, posed, camera, rows, cols, axis, problem, ray_pixel, (H, W))


def coverage(model, cluster: str, view: _View, codes: list, chunk: int = 16) -> np.ndarray:
    """(C, R) bool: whether each code's garment covers each of the view's rays (its smallest
    |C| along the ray below the meshed level)."""
    from smplicit.core.network import UDF_UNITS_PER_METRE
    from smplicit.fitting import code_tensors, decoder_trunk, ray_minima

    net = model.cluster(cluster).decoder
    problem = view.problem
    n_rays = len(view.ray_pixel)
    iso = problem.iso_mm / 1000 * UDF_UNITS_PER_METRE
    out = []
    with torch.no_grad():
        for i in range(0, len(codes), chunk):
            zc, zs = code_tensors(codes[i:i + chunk])
            u = decoder_trunk(net, problem.cluster_verts, zc, zs, problem.features).abs()
            out.append((ray_minima(u, problem.pixel, n_rays) < iso).numpy())
    return np.concatenate(out)


def probe_values(view: _View, covered: np.ndarray) -> np.ndarray:
    """(C, P) probe values of the view for each code's coverage (C, R)."""
    H, W = view.size
    out = np.zeros((len(covered), len(view.rows)), np.float32)
    for c, cov in enumerate(covered):
        pos = np.zeros((H, W), bool)
        neg = np.zeros((H, W), bool)
        pos[tuple(view.ray_pixel[cov].T)] = True
        neg[tuple(view.ray_pixel[~cov].T)] = True
        out[c] = read_probes(pos, neg, view.rows, view.cols)
    return out


def _standardise(model, cluster: str, codes: list) -> np.ndarray:
    """(C, D) codes in latent standard deviations from the mean."""
    from smplicit.fitting import code_tensors

    mean, std = latent_scale(model.cluster(cluster).latents)
    zc, zs = code_tensors(codes)
    z = torch.cat([zc, zs], 1) if zc is not None else zs
    return ((z - mean) / std).numpy()


def body_examples(model, cluster: str, rng: np.random.Generator, gen: torch.Generator,
                  cfg: StartTrainConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Examples on one random body: probes (C, P) in {-1, 0, 1}, camera axis (C, 3) and the
    codes (C, D) in latent standard deviations, for C = ``cfg.codes``."""
    view = random_view(model, cluster, rng, cfg.samples_per_ray)
    codes = [model.sample(cluster, generator=gen, scale=float(rng.uniform(*cfg.code_scale)))
             for _ in range(cfg.codes)]
    probes = probe_values(view, coverage(model, cluster, view, codes))
    return (probes, np.repeat(view.axis[None], cfg.codes, 0),
            _standardise(model, cluster, codes))


def make_examples(model, cfg: StartTrainConfig) -> dict[str, np.ndarray]:
    """``cfg.bodies`` bodies of examples (``body_examples``), with each example's body index."""
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    parts = [body_examples(model, cfg.cluster, rng, gen, cfg) for _ in range(cfg.bodies)]
    return {"probes": np.concatenate([p[0] for p in parts]),
            "axis": np.concatenate([p[1] for p in parts]),
            "z": np.concatenate([p[2] for p in parts]),
            "body": np.repeat(np.arange(cfg.bodies), cfg.codes)}


def _occlude(probes: torch.Tensor, lattice: tuple[int, int, int], cfg: StartTrainConfig,
             gen: torch.Generator) -> torch.Tensor:
    """Probes (B, P) with unknowns as occlusion makes them: a disc of the lattice's (x, y)
    cells in a share of the examples, and scattered single probes."""
    B, P = probes.shape
    nx, ny, _ = lattice
    ix = torch.arange(P) % nx
    iy = (torch.arange(P) // nx) % ny
    centre = torch.rand(B, 2, generator=gen) * torch.tensor([nx, ny])
    radius = torch.rand(B, 1, generator=gen) * 0.3 * max(nx, ny)
    d2 = (ix[None] - centre[:, :1]) ** 2 + (iy[None] - centre[:, 1:]) ** 2
    disc = (d2 < radius**2) & (torch.rand(B, 1, generator=gen) < cfg.occlusion)
    single = torch.rand(B, P, generator=gen) < cfg.dropout_probes
    return torch.where(disc | single, torch.zeros(()), probes)


def train_regressor(data: dict[str, np.ndarray], cfg: StartTrainConfig,
                    ) -> tuple[StartRegressor, dict]:
    """Fit the regressor to examples; validation on held-out bodies. Returns the network and
    its figures: mean squared error in latent standard deviations, train and validation,
    and that of predicting the mean (``val_mse_of_mean``, about 0.9 for codes drawn at
    ``code_scale``)."""
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    probes = torch.from_numpy(data["probes"])
    axis = torch.from_numpy(data["axis"])
    z = torch.from_numpy(data["z"])
    n_val = max(1, round(cfg.bodies * cfg.validation))
    val = torch.from_numpy(data["body"] >= cfg.bodies - n_val)
    train = ~val
    net = StartRegressor(probes.shape[1], z.shape[1], cfg.regressor)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps)
    tr_idx = torch.nonzero(train).squeeze(1)
    lattice = LATTICE[cfg.cluster]
    net.train()
    for _ in range(cfg.steps):
        pick = tr_idx[torch.randint(len(tr_idx), (cfg.batch,), generator=gen)]
        x = _occlude(probes[pick], lattice, cfg, gen)
        loss = ((net(x, axis[pick]) - z[pick]) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
    net.eval()
    with torch.no_grad():
        mse = lambda m: float(((net(probes[m], axis[m]) - z[m]) ** 2).mean())
        occluded = _occlude(probes[val], lattice, cfg, torch.Generator().manual_seed(7))
        val_occ = float(((net(occluded, axis[val]) - z[val]) ** 2).mean())
        figures = {"train_mse": mse(train), "val_mse": mse(val), "val_mse_occluded": val_occ,
                   "val_mse_of_mean": float((z[val] ** 2).mean()),
                   "examples": len(z), "val_examples": int(val.sum().item())}
    return net, figures
