"""Amortised starts: a small network that reads a garment's code off its mask.

The fit's brute-force search ranks a hundred codes per garment (``FitConfig.search_codes``);
this replaces it with one forward pass of a regressor trained on synthetic data
(``smplicit.training.starts``), the idea ClothWild applied to SMPLicit codes.

Input: the garment's target pixels read at a fixed lattice of probe points in the cluster's
canonical box (``ProbeLattice``), posed with the person's body and projected into the image:
+1 where the pixel is the garment's, -1 where it is surely not, 0 where unknown (another
person, a class that may lie over it, outside the image). Because the lattice lives on the
body, the same probe reads the same part of the body (the left wrist, the hem of a skirt)
whatever the pose, shape, size and place of the person in the image; the camera's axis in
the canonical frame (3,) tells the network which side it sees. Output: z_cut and z_style
in units of the cluster's latent standard deviations.

A regressor is tied to the decoder it was trained on (its latent space): the file records the
decoder's sha256, and ``load_start_regressor`` refuses one trained for other weights.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from smplicit.body import BodyOutput
from smplicit.geometry.camera import Camera, canonical_depth_axis, project_points

log = logging.getLogger(__name__)

START_FORMAT = "smplicit-start-regressor/1"

LATTICE: dict[str, tuple[int, int, int]] = {
    "upper": (18, 8, 3), "pants": (8, 16, 3), "skirt": (10, 14, 3), "hair": (8, 12, 3),
    "shoes": (6, 4, 6),
}  # fmt: skip
"""Probe points per axis (x, y, z) of each cluster's canonical box: ~400, with x and y cells
of similar size (the upper box is wide: the arms in T-pose)."""


def start_file(weights_dir: Path, cluster: str) -> Path:
    """Where a cluster's regressor lives beside its decoder weights."""
    return Path(weights_dir) / f"start_{cluster}.pt"


def _sha256(path: Path) -> str:
    from smplicit.core.model import _file_sha256  # remembered per file within the process

    return _file_sha256(Path(path))


def latent_scale(latents: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """The latent mean and standard deviation (D,) each, of (z_cut, z_style) concatenated."""
    none = torch.zeros(0)
    return (torch.cat([latents.get("z_cut_mean", none), latents["z_style_mean"]]),
            torch.cat([latents.get("z_cut_std", none), latents["z_style_std"]]))


def probe_points(model, cluster: str, shape: torch.Tensor) -> torch.Tensor:
    """(P, 3) canonical probe points: cell centres of ``LATTICE[cluster]`` in the cluster's
    box on the body of ``shape`` (1, S), x fastest."""
    lo, hi = model.box(cluster, shape)
    n = LATTICE[cluster]
    axes = [(torch.arange(k, dtype=torch.float32) + 0.5) / k for k in n]
    gz, gy, gx = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    unit = torch.stack([gx, gy, gz], -1).reshape(-1, 3)
    return lo + unit * (hi - lo)


def probe_pixels(model, cluster: str, shape: torch.Tensor, posed: BodyOutput,
                 camera: Camera) -> tuple[np.ndarray, np.ndarray, torch.Tensor, torch.Tensor]:
    """Where the probes land in the image.

    Returns rows (P,), cols (P,) int pixel indices (may lie outside the image); the canonical
    probes (P, 3) and the same posed, world frame (P, 3).
    """
    canon_pts = probe_points(model, cluster, shape)
    with torch.no_grad():
        canon = model.body.canonical(shape, model.spec(cluster).canonical_pose)
        world = model.body.skin_points(canon_pts[None], canon, posed)[0]
        uv, depth = project_points(world[None], camera)
    uv = uv[0].numpy()
    cols = np.floor(uv[:, 0]).astype(np.int64)
    rows = np.floor(uv[:, 1]).astype(np.int64)
    behind = depth[0].numpy() <= 0
    rows[behind] = -1
    return rows, cols, canon_pts, world


def read_probes(positive: np.ndarray, negative: np.ndarray, rows: np.ndarray,
                cols: np.ndarray) -> np.ndarray:
    """(P,) float32: +1 positive pixel, -1 negative, 0 unknown or outside the image."""
    H, W = positive.shape
    inside = (rows >= 0) & (rows < H) & (cols >= 0) & (cols < W)
    r, c = np.clip(rows, 0, H - 1), np.clip(cols, 0, W - 1)
    value = positive[r, c].astype(np.float32) - negative[r, c].astype(np.float32)
    return np.where(inside, value, 0.0).astype(np.float32)


def camera_axis(canon_pts: torch.Tensor, world: torch.Tensor, camera: Camera) -> torch.Tensor:
    """(3,) the camera's axis in the canonical frame, from the probes in both frames."""
    return canonical_depth_axis(canon_pts, world, camera)


@dataclass(frozen=True)
class RegressorConfig:
    """Size of a start regressor."""

    hidden: int = 128
    """Width of the two hidden layers."""
    dropout: float = 0.5
    """Dropout after each hidden layer, in training."""


class StartRegressor(nn.Module):
    """Probe values (B, P) and camera axis (B, 3) -> z (B, n_z_cut + n_z_style), in latent
    standard deviations from the latent mean (``to_code`` turns them into a code)."""

    def __init__(self, n_probes: int, n_out: int, cfg: RegressorConfig = RegressorConfig()):
        super().__init__()
        self.n_probes, self.n_out, self.cfg = n_probes, n_out, cfg
        self.net = nn.Sequential(
            nn.Linear(n_probes + 3, cfg.hidden), nn.ReLU(), nn.Dropout(cfg.dropout),
            nn.Linear(cfg.hidden, cfg.hidden), nn.ReLU(), nn.Dropout(cfg.dropout),
            nn.Linear(cfg.hidden, n_out))

    def forward(self, probes: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([probes, axis], -1))


class ClusterStart:
    """A loaded regressor for one cluster, bound to its decoder's latent statistics."""

    def __init__(self, cluster: str, net: StartRegressor, latents: dict[str, torch.Tensor],
                 path: Path | None = None):
        self.cluster, self.net, self.path = cluster, net.eval(), path
        self.n_z_cut = len(latents["z_cut_mean"]) if "z_cut_mean" in latents else 0
        self.mean, self.std = latent_scale(latents)

    def predict(self, model, shape: torch.Tensor, posed: BodyOutput, camera: Camera,
                positive: np.ndarray, negative: np.ndarray):
        """The predicted ``GarmentCode`` (named ``regressed``) of a garment whose target
        pixels are ``positive``, ``negative`` (H, W) bool, on this body and camera."""
        rows, cols, canon_pts, world = probe_pixels(model, self.cluster, shape, posed, camera)
        probes = torch.from_numpy(read_probes(positive, negative, rows, cols))
        axis = camera_axis(canon_pts, world, camera)
        with torch.no_grad():
            z = self.mean + self.std * self.net(probes[None], axis[None])[0]
        return self.code_from(z)

    def code_from(self, z: torch.Tensor):
        """The ``GarmentCode`` (named ``regressed``) of a concatenated (z_cut, z_style) (D,)."""
        from smplicit.core.model import GarmentCode

        z_cut = z[:self.n_z_cut] if self.n_z_cut else None
        return GarmentCode(self.cluster, z_cut, z[self.n_z_cut:], "regressed")


def save_start_regressor(path: Path, cluster: str, net: StartRegressor, decoder_file: Path,
                         info: dict) -> None:
    """Write a regressor (write then rename), tied to ``decoder_file``'s content."""
    import json

    payload = {"format": START_FORMAT, "cluster": cluster, "n_probes": net.n_probes,
               "n_out": net.n_out, "hidden": net.cfg.hidden, "lattice": list(LATTICE[cluster]),
               "decoder_sha256": _sha256(decoder_file), "state": net.state_dict(),
               "info": json.dumps(info, sort_keys=True)}
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def load_start_regressor(weights) -> ClusterStart | None:
    """The regressor beside a cluster's weights (``model.ClusterWeights``), or None when there
    is none, or it was trained for other decoder weights or another probe lattice (logged)."""
    path = start_file(weights.path.parent, weights.cluster)
    if not path.is_file():
        return None
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file: search instead
        log.warning("%s: not a start regressor (%s); searching instead", path, exc)
        return None
    if not isinstance(payload, dict) or payload.get("format") != START_FORMAT:
        log.warning("%s: not a %s file; searching instead", path, START_FORMAT)
        return None
    if payload["decoder_sha256"] != _sha256(weights.path):
        log.warning("%s was trained for other %s weights than %s; searching instead",
                    path, weights.cluster, weights.path)
        return None
    if tuple(payload["lattice"]) != LATTICE[weights.cluster]:
        log.warning("%s: probe lattice %s, expected %s; searching instead", path,
                    payload["lattice"], LATTICE[weights.cluster])
        return None
    return ClusterStart(weights.cluster, _network(payload), weights.latents, path)


def _network(payload: dict) -> StartRegressor:
    """The network a regressor file holds."""
    net = StartRegressor(payload["n_probes"], payload["n_out"],
                         RegressorConfig(hidden=payload["hidden"]))
    net.load_state_dict(payload["state"])
    return net


def read_network(path: Path) -> StartRegressor:
    """The network of a regressor file, without the checks of ``load_start_regressor``
    (for benchmarks of a file not yet beside its weights)."""
    return _network(torch.load(path, map_location="cpu", weights_only=True))
