"""Colours for the GLB: material base colours (``rgba``) and vertex colours (COLOR_0, which
glTF reads as linear; ``srgb_to_linear`` converts the image's sRGB colours)."""

from __future__ import annotations

from typing import Any

import numpy as np

from smplicit.gltf.buffers import FLOAT, UINT8
from smplicit.render.render import srgb_to_linear as linear_of_srgb

DEFAULT_COLOR: tuple[int, int, int] = (180, 180, 180)
"""Colour of a layer that ``LAYER_COLORS`` does not name."""


def rgba(color: Any, where: str = "colour") -> list[int]:
    """sRGB colour as 4 ints 0..255: 3 or 4 ints 0..255, or floats in [0, 1]."""
    c = np.asarray(color, np.float64)
    if c.shape not in ((3,), (4,)) or not np.all(np.isfinite(c)) or c.min() < 0:
        raise ValueError(f"{where}: expected 3 or 4 numbers (0..255, or floats in [0, 1]), "
                         f"got {color!r}")
    if np.issubdtype(np.asarray(color).dtype, np.floating) and c.max() <= 1.0:
        c = c * 255.0
    if c.max() > 255:
        raise ValueError(f"{where}: colour components above 255: {color!r}")
    out = [round(float(x)) for x in c]
    return out + [255] * (4 - len(out))


def srgb_to_linear(colors: np.ndarray) -> np.ndarray:
    """sRGB vertex colours -> the linear values glTF's COLOR_0 holds (the image colours of
    ``smplicit.render.vertex_colors`` are sRGB). colors: (V, 3|4) uint8, or floats in [0, 1].
    Returns (V, 3|4) float32; alpha, if any, is left linear as it came."""
    c = np.asarray(colors)
    if c.ndim != 2 or c.shape[1] not in (3, 4):
        raise ValueError(f"srgb_to_linear: expected (V, 3) or (V, 4) colours, got {c.shape}")
    x = c.astype(np.float64) / 255.0 if c.dtype == np.uint8 else c.astype(np.float64)
    rgb = x[:, :3]
    x[:, :3] = linear_of_srgb(rgb)
    return x.astype(np.float32)


def vertex_color_data(colors: Any, count: int, where: str) -> tuple[np.ndarray, int, bool]:
    """COLOR_0 data: uint8 -> normalised uint8 VEC4 (attributes are 4-byte aligned, so RGB
    gets an opaque alpha); float in [0, 1] -> float32 VEC3/VEC4."""
    c = np.asarray(colors)
    if c.ndim != 2 or c.shape != (count, c.shape[1]) or c.shape[1] not in (3, 4):
        raise ValueError(f"{where}: vertex colours must be ({count}, 3) or ({count}, 4), got "
                         f"{c.shape}")
    if c.dtype == np.uint8:
        if c.shape[1] == 3:
            c = np.concatenate([c, np.full((count, 1), 255, np.uint8)], 1)
        return c, UINT8, True
    if not np.issubdtype(c.dtype, np.floating) or not np.all(np.isfinite(c)) or (
            c.size and (c.min() < 0 or c.max() > 1)):
        raise ValueError(f"{where}: vertex colours must be uint8 or floats in [0, 1], got "
                         f"{c.dtype}" + (f" in [{c.min():.3g}, {c.max():.3g}]" if c.size else ""))
    return c.astype(np.float32), FLOAT, False

