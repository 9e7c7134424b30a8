"""The image operations on masks for which OpenCV is the faster tool, with scipy's results.

``benchmarks/bench_image_ops.py`` measures each against ``scipy.ndimage`` (figures in
``docs/performance.md``); every function here returns exactly what the scipy call named in
its docstring returns, which stays beside it as the reference (``*_reference``).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

__all__ = ["distance_to_zero", "distance_to_zero_reference"]

# OpenCV's float32 distances may be one unit in the last place off (which one depends on its
# threads); below this their squares round back to the exact integers (error < 0.13 px^2).
_EXACT_BELOW_PX = 1024.0


def distance_to_zero(mask: np.ndarray) -> np.ndarray:
    """(H, W) float64 Euclidean distance, pixels, from every nonzero pixel of ``mask`` (H, W)
    (bool or integer) to the nearest zero pixel; 0 on zero pixels.

    Exactly ``scipy.ndimage.distance_transform_edt(mask)``, faster: OpenCV's exact
    transform gives float32 distances, whose squares are rounded back to the integers they
    are, and the root taken in float64. Masks without a zero pixel, or with a distance of
    1024 pixels or more, go to scipy.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"distance_to_zero: expected an (H, W) mask, got shape {mask.shape}")
    nonzero = np.ascontiguousarray(mask != 0)
    if nonzero.all() or not nonzero.size:
        return distance_to_zero_reference(mask)
    d32 = cv2.distanceTransform(nonzero.view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    if d32.max() >= _EXACT_BELOW_PX:
        return distance_to_zero_reference(mask)
    squared = np.rint(np.square(d32, dtype=np.float64))
    return np.sqrt(squared, out=squared)


def distance_to_zero_reference(mask: np.ndarray) -> np.ndarray:
    """``distance_to_zero`` as scipy computes it."""
    return ndimage.distance_transform_edt(mask)
