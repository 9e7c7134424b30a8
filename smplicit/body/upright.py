"""Which way is up in a scene: the people of one photo stand on one floor, along one axis.

A body's own up is the body model's +Y turned by its root orientation. The scene's up is the
mean of its people's; where that lies within ``snap_deg`` of the frame's Y axis (native scenes
are Y-up; FrankMocap bodies live in the assumed camera's frame, y down), it is that axis, not
the estimates' lean.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from smplicit.body.lbs import axis_angle_to_matrix

__all__ = ["body_up", "scene_up"]


def body_up(root: Sequence[float]) -> np.ndarray:
    """(3,) unit up axis of a body whose root orientation is the axis-angle ``root`` (3,)."""
    return axis_angle_to_matrix(torch.tensor(root, dtype=torch.float64))[:, 1].numpy()


def scene_up(roots: Sequence[Sequence[float]], snap_deg: float | None = 30.0) -> np.ndarray:
    """(3,) unit world up of people with root orientations ``roots`` (N, 3): their mean up,
    snapped to +-Y within ``snap_deg`` (None: never snapped); world +Y without people."""
    ups = [body_up(r) for r in roots]
    up = np.mean(ups, axis=0) if ups else np.array([0.0, 1.0, 0.0])
    up = up / max(float(np.linalg.norm(up)), 1e-9)
    if snap_deg is not None and abs(up[1]) >= np.cos(np.radians(snap_deg)):
        up = np.array([0.0, np.sign(up[1]), 0.0])
    return up
