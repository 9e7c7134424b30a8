"""Debug pictures of the scored views: the truth beside the fit, one row per view.

Each pixel is coloured by the layer group of its nearest surface (``smplicit.formats.layered``'s
layer colours; bodies in skin), with a dark line where the person changes, from the same code maps
the IoUs are counted on (``views.label_view``). A held-out view shows what the input view
cannot: hair behind the head, shoes and people in depth.
"""

from __future__ import annotations

import numpy as np

from smplicit.benchmark.views import OWNERS
from smplicit.formats.layered import LAYER_COLORS

__all__ = ["code_picture", "scored_views_picture", "views_picture"]

_GROUP_LAYER = {"body": "body", "upper+coat": "upper", "pants": "pants", "skirt": "skirt",
                "hair": "hair", "shoes": "shoes"}
_PALETTE = np.array([LAYER_COLORS[_GROUP_LAYER[o]] for o in OWNERS], np.uint8)
_BACKGROUND = np.array([255, 255, 255], np.uint8)
_EDGE = np.array([20, 20, 20], np.uint8)


def code_picture(codes: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 picture of an (H, W) code map (``person * 8 + owner``, -1 none)."""
    codes = np.asarray(codes)
    out = np.empty((*codes.shape, 3), np.uint8)
    out[:] = _BACKGROUND
    seen = codes >= 0
    out[seen] = _PALETTE[codes[seen] % 8]
    person = np.where(seen, codes // 8, -1)
    edge = np.zeros(codes.shape, bool)
    edge[:, 1:] |= person[:, 1:] != person[:, :-1]
    edge[1:] |= person[1:] != person[:-1]
    out[edge & seen] = _EDGE
    return out


def views_picture(rows: list[tuple[str, np.ndarray, np.ndarray]], gap: int = 4) -> np.ndarray:
    """(sum H + gaps, 2 W + gap, 3) uint8: per row (its name, true codes (H, W), fitted codes
    (H, W)) the truth on the left and the fit on the right, with the name written on both."""
    from PIL import Image, ImageDraw

    tiles = []
    for name, true_codes, fit_codes in rows:
        pair = [code_picture(true_codes), code_picture(fit_codes)]
        h = pair[0].shape[0]
        row = np.concatenate([pair[0], np.full((h, gap, 3), 128, np.uint8), pair[1]], 1)
        image = Image.fromarray(row)
        draw = ImageDraw.Draw(image)
        w = pair[0].shape[1]
        draw.text((4, 2), f"truth, {name}", fill=(0, 0, 0))
        draw.text((w + gap + 4, 2), f"fit, {name}", fill=(0, 0, 0))
        tiles.append(np.asarray(image))
    if not tiles:
        return np.full((1, 1, 3), 255, np.uint8)
    width = max(t.shape[1] for t in tiles)
    padded = [np.pad(t, ((0, gap), (0, width - t.shape[1]), (0, 0)), constant_values=128)
              for t in tiles]
    return np.concatenate(padded, 0)[:-gap]


def scored_views_picture(codes: dict[str, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """``views_picture`` of ``score_views``' code maps: the input view and the held-out views
    as the alignment scores them (the translated variants left out)."""
    rows = [(k.replace("_truth", "").replace("heldout_", "held-out "), *v)
            for k, v in codes.items() if not k.endswith("_translated")]
    return views_picture(rows)
