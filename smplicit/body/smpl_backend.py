"""SMPL body backend, for users who supply their own SMPL model file (non-commercial licence).

The file is read with the restricted unpickler (``.pkl``, chumpy arrays included) or as an
``.npz``; ``smplx.SMPL`` holds the model data, and posing goes through the same LBS kernel as
every backend (plus SMPL's pose blend shapes), so results equal ``smplx``'s own forward.
SMPL's native frame is already the canonical frame of ``docs/conventions.md`` and is used as
is: the official SMPLicit checkpoints were trained in it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from smplicit.body.base import BodyModel, RestBody
from smplicit.body.joints import NUM_JOINTS, SMPL_PARENTS
from smplicit.formats.safe_pickle import load_pickle

REQUIRED_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "f")


def read_smpl_file(path: str | Path) -> dict:
    """Read an SMPL model file (.pkl or .npz) into a dict of arrays, validating its layout."""
    path = Path(path)
    if path.is_dir():
        candidates = sorted(path.glob("SMPL_NEUTRAL.*")) or sorted(path.glob("*.pkl"))
        if not candidates:
            raise FileNotFoundError(f"{path}: no SMPL_NEUTRAL.pkl/.npz in this folder")
        path = candidates[0]
    if not path.exists():
        raise FileNotFoundError(f"{path}: SMPL model file not found")
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    else:
        data = load_pickle(path)
    if not isinstance(data, dict):
        # ValueError, as every other unusable model file: callers report those by name
        raise ValueError(f"{path}: an SMPL model file holds a dict, got {type(data).__name__}")  # noqa: TRY004
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise ValueError(f"{path}: SMPL model file lacks {missing}")
    V = np.asarray(data["v_template"]).shape[0]
    expected = {
        "v_template": (V, 3),
        "weights": (V, NUM_JOINTS),
        "J_regressor": (NUM_JOINTS, V),
        "posedirs": (V, 3, 9 * (NUM_JOINTS - 1)),
    }
    for key, shape in expected.items():
        got = tuple(data[key].shape)
        if got != shape:
            raise ValueError(f"{path}: {key} must have shape {shape}, got {got}")
    if np.asarray(data["shapedirs"]).shape[:2] != (V, 3):
        raise ValueError(f"{path}: shapedirs must be ({V}, 3, S), got {data['shapedirs'].shape}")
    if "kintree_table" in data:
        parents = np.asarray(data["kintree_table"])[0].astype(np.int64)
        parents[0] = -1
        if tuple(parents.tolist()) != SMPL_PARENTS:
            raise ValueError(f"{path}: kintree_table is not the 24-joint SMPL tree")
    data["path"] = str(path)
    return data


class SMPLBody(BodyModel):
    """SMPL behind the :class:`BodyModel` interface. Shape: (B, num_betas) betas."""

    name = "smpl"

    def __init__(self, model_path: str | Path, num_betas: int = 10):
        super().__init__()
        import smplx
        from smplx.utils import Struct

        data = read_smpl_file(model_path)
        self.model_path = data.pop("path")
        layer = smplx.SMPL(
            model_path=self.model_path, data_struct=Struct(**data), num_betas=num_betas
        )
        self.num_shape_params = layer.num_betas
        self.register_buffer("v_template", layer.v_template.float(), persistent=False)
        self.register_buffer("shapedirs", layer.shapedirs.float(), persistent=False)
        self.register_buffer("posedirs", layer.posedirs.float(), persistent=False)
        self.register_buffer("J_regressor", layer.J_regressor.float(), persistent=False)
        self.register_buffer("weights", layer.lbs_weights.float(), persistent=False)
        self.register_buffer("faces", layer.faces_tensor.long(), persistent=False)
        self._reference = [layer]  # smplx's own layer, for tests that compare against it

    def default_shape(self, batch_size: int = 1) -> torch.Tensor:
        return torch.zeros(batch_size, self.num_shape_params)

    def rest(self, shape: torch.Tensor) -> RestBody:
        shape = self.check_shape(shape)
        verts = self.v_template + torch.einsum("bl,vcl->bvc", shape, self.shapedirs)
        joints = torch.einsum("jv,bvc->bjc", self.J_regressor, verts)
        return RestBody(verts, joints)

    def pose_correctives(self, rest: RestBody, rotmats: torch.Tensor) -> torch.Tensor:
        B = rotmats.shape[0]
        eye = torch.eye(3, dtype=rotmats.dtype, device=rotmats.device)
        feature = (rotmats[:, 1:] - eye).reshape(B, -1)  # (B, 207)
        return (feature @ self.posedirs).reshape(B, -1, 3)
