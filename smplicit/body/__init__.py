"""Body models behind one interface: Anny (open default) and SMPL (user-supplied file)."""

from __future__ import annotations

from dataclasses import dataclass

from smplicit.body.base import (
    CANONICAL_POSES,
    SHAPE_HI,
    SHAPE_LO,
    BodyModel,
    BodyOutput,
    RestBody,
    canonical_pose,
    farthest_point_sampling,
    random_shape,
)
from smplicit.body.joints import NUM_JOINTS, PART_NAMES, SMPL_JOINT_NAMES, SMPL_PARENTS


@dataclass(frozen=True)
class BodyConfig:
    """Which body model to use."""

    model: str = "anny"
    """``anny`` (default, open) or ``smpl`` (needs ``smpl_path``)."""
    smpl_path: str = ""
    """Path to a user-supplied SMPL model file (.pkl or .npz) or its folder."""
    num_betas: int = 10
    """SMPL shape coefficients used."""


_BODY_CACHE: dict[BodyConfig, BodyModel] = {}


def build_body_model(cfg: BodyConfig | None = None) -> BodyModel:
    """Build (once per process and config) the body model a config names."""
    cfg = cfg or BodyConfig()
    if cfg not in _BODY_CACHE:
        if cfg.model == "anny":
            from smplicit.body.anny_backend import AnnyBody

            _BODY_CACHE[cfg] = AnnyBody()
        elif cfg.model == "smpl":
            if not cfg.smpl_path:
                raise ValueError("body.model=smpl needs body.smpl_path (your SMPL model file)")
            from smplicit.body.smpl_backend import SMPLBody

            _BODY_CACHE[cfg] = SMPLBody(cfg.smpl_path, cfg.num_betas)
        else:
            raise ValueError(f"unknown body model {cfg.model!r}; expected 'anny' or 'smpl'")
    return _BODY_CACHE[cfg]


__all__ = [
    "CANONICAL_POSES",
    "NUM_JOINTS",
    "PART_NAMES",
    "SHAPE_HI",
    "SHAPE_LO",
    "SMPL_JOINT_NAMES",
    "SMPL_PARENTS",
    "BodyConfig",
    "BodyModel",
    "BodyOutput",
    "RestBody",
    "build_body_model",
    "canonical_pose",
    "farthest_point_sampling",
    "random_shape",
]
