"""The official SMPLicit checkpoints and cluster files, for users who have them (and SMPL).

The official release (non-commercial; never shipped here) has a ``checkpoints/`` folder with
``upperclothes.pth``, ``pants.pth``, ``skirts.pth``, ``hair.pth``, ``shoes.pth`` (plain
state dicts of the decoder in ``smplicit.core.network``) and a ``clusters/`` folder of ``.npy``
files mapping a cluster count K to the K SMPL vertex indices of P_beta. Its conventions,
reproduced by :func:`official_spec` (box in metres, canonical frame; level on
``-100 * output``)::

    upper  upperclothes.pth  indexs_clusters_tshirt_smpl.npy  T   [-0.8, -0.4, -0.3]..[0.8, 0.6, 0.3]      -0.055
    pants  pants.pth         clusters_lowerbody.npy           A*  [-0.3, -1.2, -0.3]..[0.3, 0.0, 0.3]      -0.08
    skirt  skirts.pth        clusters_lowerbody.npy           A*  [-0.3, -1.2, -0.3]..[0.3, 0.0, 0.3]      -0.05
    hair   hair.pth          clusters_hairs.npy               T   [-0.35, -0.42, -0.33]..[0.35, 0.68, 0.37] -2.0
    shoes  shoes.pth         clusters_shoes.npy               T   [-0.1, -1.4, -0.2]..[0.25, -0.6, 0.3]    -0.04

T is SMPL's zero pose, A* the pose with ``pose[5] = 0.04, pose[8] = -0.04`` (our ``"a"``).
The official code meshes ``-100 * output`` at the level; the output is in units of 100 mm,
so the level is ``-level`` millimetres of unsigned distance (0.055 mm for upper clothes:
the official networks reach ~0 on the surface).

Checkpoints load with ``torch.load(weights_only=True)`` and cluster files with a restricted
unpickler (numpy object arrays are pickles): neither can run code.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from smplicit.core.clusters import ClusterSpec
from smplicit.core.network import DecoderConfig, GarmentDecoder
from smplicit.formats.safe_pickle import RestrictedUnpickler, UnsafePickleError

__all__ = ["OFFICIAL_CLUSTERS", "OfficialCluster", "OfficialClusterWeights",
           "load_cluster_indices", "official_spec"]


@dataclass(frozen=True)
class OfficialCluster:
    """One official garment model's files and conventions."""

    checkpoint: str
    clusters_file: str
    canonical_pose: str
    box_min: tuple[float, float, float]
    box_max: tuple[float, float, float]
    threshold: float
    """The official iso-level on ``-100 * output``."""


OFFICIAL_CLUSTERS: dict[str, OfficialCluster] = {
    "upper": OfficialCluster("upperclothes.pth", "indexs_clusters_tshirt_smpl.npy", "t",
                             (-0.8, -0.4, -0.3), (0.8, 0.6, 0.3), -0.055),
    "pants": OfficialCluster("pants.pth", "clusters_lowerbody.npy", "a",
                             (-0.3, -1.2, -0.3), (0.3, 0.0, 0.3), -0.08),
    "skirt": OfficialCluster("skirts.pth", "clusters_lowerbody.npy", "a",
                             (-0.3, -1.2, -0.3), (0.3, 0.0, 0.3), -0.05),
    "hair": OfficialCluster("hair.pth", "clusters_hairs.npy", "t",
                            (-0.35, -0.42, -0.33), (0.35, 0.68, 0.37), -2.0),
    "shoes": OfficialCluster("shoes.pth", "clusters_shoes.npy", "t",
                             (-0.1, -1.4, -0.2), (0.25, -0.6, 0.3), -0.04),
}


def official_spec(cluster: str) -> ClusterSpec:
    """The :class:`ClusterSpec` of an official model: fixed box, official pose and level."""
    official = OFFICIAL_CLUSTERS[cluster]
    return ClusterSpec(cluster, official.canonical_pose, (), DecoderConfig.preset(cluster)
                       .num_clusters, (), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                       iso_mm=-official.threshold,
                       fixed_box=(official.box_min, official.box_max))


def _read_npy(path: Path):
    """A ``.npy`` file's content; object arrays through the restricted unpickler."""
    data = path.read_bytes()
    stream = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(stream)
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)
        _, _, dtype = read_header(stream)
    except Exception as exc:  # noqa: BLE001 -- anything unreadable is reported the same way
        raise ValueError(f"{path}: not a .npy file ({exc})") from None
    if dtype.hasobject:
        try:
            return RestrictedUnpickler(stream, str(path)).load()
        except UnsafePickleError:
            raise
        except Exception as exc:  # noqa: BLE001 -- truncated or corrupt: one clear error
            raise ValueError(f"{path}: unreadable object array ({exc})") from None
    return np.load(io.BytesIO(data), allow_pickle=False)


def load_cluster_indices(path: str | Path, k: int, num_vertices: int) -> np.ndarray:
    """The K body-vertex indices of P_beta from an official cluster file.

    Accepted contents: a dict ``{K: indices}`` (saved as a 0-d object array), an object array
    whose entry K holds the indices, or a plain (K,) integer array.

    Raises:
        FileNotFoundError, UnsafePickleError, or ValueError naming the file and the problem
        (no entry for K, wrong count, indices outside the body's vertices).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: official cluster file not found")
    content = _read_npy(path)
    if isinstance(content, np.ndarray) and content.dtype.hasobject and content.ndim == 0:
        content = content.item()
    if isinstance(content, dict):
        if k not in content:
            raise ValueError(f"{path}: no entry for {k} clusters (has {sorted(content)[:10]})")
        indices = content[k]
    elif isinstance(content, np.ndarray) and content.dtype.hasobject:
        if content.ndim != 1 or len(content) <= k:
            raise ValueError(f"{path}: object array of shape {content.shape} has no entry {k}")
        indices = content[k]
    else:
        indices = content
    indices = np.asarray(indices).reshape(-1)
    if not np.issubdtype(indices.dtype, np.integer) or len(indices) != k:
        raise ValueError(f"{path}: expected {k} integer vertex indices, got {len(indices)} of "
                         f"{indices.dtype}")
    if indices.min() < 0 or indices.max() >= num_vertices:
        raise ValueError(f"{path}: vertex indices must lie in [0, {num_vertices}), got "
                         f"[{indices.min()}, {indices.max()}] (cluster files index SMPL's 6890 "
                         "vertices: use body.model=smpl)")
    return indices.astype(np.int64)


class OfficialClusterWeights:
    """An official checkpoint behind the interface of ``smplicit.core.model.ClusterWeights``:
    no cut encoder, no latent statistics, no prototypes (fits start from zero codes, as the
    official fitting did)."""

    official = True
    start = None  # no start regressor: it needs the latent statistics

    def __init__(self, cluster: str, checkpoints_dir: Path, clusters_dir: Path,
                 num_vertices: int):
        official = OFFICIAL_CLUSTERS[cluster]
        self.cluster = cluster
        self.spec = official_spec(cluster)
        self.path = Path(checkpoints_dir) / official.checkpoint
        try:
            state = torch.load(self.path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise FileNotFoundError(f"{self.path}: official checkpoint not found") from None
        except Exception as exc:
            raise ValueError(f"{self.path}: not a checkpoint state dict ({exc})") from exc
        if isinstance(state, dict) and "state_dict" in state:
            state = state["state_dict"]
        self.decoder = GarmentDecoder(self.spec.decoder)
        try:
            self.decoder.load_state_dict(state, strict=True)
        except (RuntimeError, TypeError, AttributeError) as exc:
            raise ValueError(f"{self.path}: does not match the official {cluster} network "
                             f"({exc})") from None
        self.decoder.eval()
        self.vertex_indices = torch.from_numpy(load_cluster_indices(
            Path(clusters_dir) / official.clusters_file, self.spec.num_clusters, num_vertices))
        self.cut_encoder = None
        self.latents: dict[str, torch.Tensor] = {}
        self.prototypes: dict = {}
        self.train_config: dict = {"official": True}
