"""Index pass of point clouds: each point a disc facing the camera, the nearest cloud wins.

For bodies known only as points, such as FrankMocap's image-space vertices before any body
model is fitted to them: their silhouettes and who hides whom, without a mesh.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import binary_erosion, grey_erosion

from smplicit.geometry.camera import Camera
from smplicit.render.render import IndexPass

__all__ = ["splat_index"]


def _disc(radius: int) -> np.ndarray:
    yy, xx = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    return xx * xx + yy * yy <= radius * radius


def splat_index(clouds: list[np.ndarray], camera: Camera, radius_m: float = 0.015) -> IndexPass:
    """Index and depth pass of point clouds.

    Each point covers the pixels within ``radius_m`` of it, as seen at its cloud's median
    depth (at least one pixel), at the point's own depth, and the cover's outline is then
    drawn back in by the same radius (a closing: gaps narrower than the discs close, the
    silhouette does not grow). Every pixel shows the nearest cover. A radius about the
    points' spacing closes the surface between them (SMPL's 6890 vertices lie 1-2 cm apart).

    Args:
        clouds: P arrays (N_p, 3), world frame, metres. Points behind the camera are ignored.
        camera: the view (its width and height are the pass's).
        radius_m: disc radius, metres.
    Returns:
        ``IndexPass`` with ``mesh_index`` (H, W) int32, the cloud's index (-1 none), ``depth``
        (H, W) float32 metres (inf none), ``backend`` "splat".
    """
    H, W = camera.height, camera.width
    index = np.full((H, W), -1, np.int32)
    depth = np.full((H, W), np.inf, np.float32)
    rot, trans = camera.R_array, camera.t_array
    for p, cloud in enumerate(clouds):
        cam = np.asarray(cloud, np.float64).reshape(-1, 3) @ rot.T + trans
        cam = cam[cam[:, 2] > 0]
        if not len(cam):
            continue
        z = cam[:, 2]
        u = np.floor(camera.fx * cam[:, 0] / z + camera.cx).astype(np.int64)
        v = np.floor(camera.fy * cam[:, 1] / z + camera.cy).astype(np.int64)
        r = max(1, int(np.ceil(radius_m * camera.fx / float(np.median(z)))))
        # The cloud's own window (its discs included), clipped to the image.
        top, bottom = max(int(v.min()) - r, 0), min(int(v.max()) + r + 1, H)
        left, right = max(int(u.min()) - r, 0), min(int(u.max()) + r + 1, W)
        if top >= bottom or left >= right:
            continue
        # Points just off the image still cover pixels inside it: a margin of r around.
        h, w = bottom - top + 2 * r, right - left + 2 * r
        rows, cols = v - top + r, u - left + r
        inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        near = np.full((h, w), np.inf)
        np.minimum.at(near, (rows[inside], cols[inside]), z[inside])
        # A closing: the discs fill the gaps between points, then the outline moves back in
        # by the radius, so the silhouette does not grow by it.
        disc = _disc(r)
        near = grey_erosion(near, footprint=disc, mode="constant", cval=np.inf)
        near[~binary_erosion(np.isfinite(near), structure=disc)] = np.inf
        near = near[r:h - r, r:w - r].astype(np.float32)
        window = depth[top:bottom, left:right]
        closer = near < window
        window[closer] = near[closer]
        index[top:bottom, left:right][closer] = p
    return IndexPass(mesh_index=index, depth=depth, backend="splat")
