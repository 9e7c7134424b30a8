"""Label maps as images: reading them by index, checking their values, colour previews.

Reading (``read_label_map``) is always by index: a palette ('P') PNG gives its indices (PIL
keeps them; OpenCV would turn them into colours, so cv2 is never used for label maps), 8- and
16-bit greyscale maps give their values, and an RGB map is decoded with a palette by exact
colour match. JPEG label maps are refused: lossy compression changes label values.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from smplicit.formats.label_schemes import LabelMapError, LabelScheme

__all__ = ["check_label_values", "colorize_labels", "read_label_map"]



def _describe_colours(codes: np.ndarray, counts: np.ndarray, limit: int = 8) -> str:
    shown = [f"({c >> 16}, {(c >> 8) & 255}, {c & 255}) x{n}"
             for c, n in zip(codes[:limit].tolist(), counts[:limit].tolist(), strict=True)]
    more = f" and {len(codes) - limit} more" if len(codes) > limit else ""
    return ", ".join(shown) + more


def read_label_map(source: bytes | str | Path,
                   palette: Mapping[int, Sequence[int]] | None = None,
                   where: str | None = None) -> np.ndarray:
    """Read a label map by index.

    Args:
        source: PNG bytes, or the path of a PNG file.
        palette: label index -> (r, g, b); needed only for RGB colour-coded maps, decoded by
            exact colour match.
        where: what to call the map in errors (default: the path, or "label map").

    Returns:
        (H, W) int32 label indices.

    Raises:
        LabelMapError naming ``where``: not an image, a JPEG, an RGB map without palette or
        with colours the palette lacks, an unsupported image mode, negative values.
    """
    from PIL import Image  # only label-map reading needs PIL

    if isinstance(source, bytes | bytearray | memoryview):
        data, where = bytes(source), where or "label map"
    else:
        where = where or str(source)
        try:
            data = Path(source).read_bytes()
        except OSError as exc:
            raise LabelMapError(f"cannot read label map {where}: {exc.strerror or exc}") from exc
    try:
        with Image.open(io.BytesIO(data)) as image:
            image.load()
            fmt, mode, array = image.format, image.mode, np.array(image)
    except Exception as exc:  # PIL raises many types for broken files
        raise LabelMapError(f"{where}: not a readable image ({type(exc).__name__}: {exc})") \
            from exc
    if fmt == "JPEG":
        raise LabelMapError(f"{where}: label maps must be lossless (PNG); JPEG compression "
                            "changes label values")
    if mode in ("P", "L", "1", "I;16", "I;16L", "I;16B", "I"):
        labels = array.astype(np.int32)
    elif mode in ("PA", "LA"):
        labels = array[..., 0].astype(np.int32)
    elif mode in ("RGB", "RGBA"):
        labels = _decode_colours(array[..., :3], palette, where)
    else:
        raise LabelMapError(f"{where}: unsupported image mode {mode!r}; use a palette PNG, "
                            "8/16-bit greyscale, or RGB with a palette")
    if labels.size and labels.min() < 0:
        raise LabelMapError(f"{where}: negative label values")
    return labels


def _decode_colours(rgb: np.ndarray, palette: Mapping[int, Sequence[int]] | None,
                    where: str) -> np.ndarray:
    if palette is None:
        raise LabelMapError(
            f"{where}: an RGB colour-coded label map needs a palette (label index -> colour) "
            "to be read; give one (the scheme's colours or cloth_segmentation.palette), or "
            "save the map as a palette PNG or 8-bit greyscale of label indices")
    rgb = rgb.astype(np.int64)
    codes = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    uniq, inverse, counts = np.unique(codes, return_inverse=True, return_counts=True)
    lookup = {(int(r) << 16) | (int(g) << 8) | int(b): int(i) for i, (r, g, b) in palette.items()}
    unknown = np.array([c not in lookup for c in uniq.tolist()])
    if unknown.any():
        raise LabelMapError(
            f"{where}: colours not in the palette: "
            f"{_describe_colours(uniq[unknown], counts[unknown])} (colour x pixel count)")
    values = np.array([lookup[c] for c in uniq.tolist()], dtype=np.int32)
    return values[inverse].reshape(codes.shape)


def _index_list(indices) -> str:
    ordered = sorted(indices)
    if ordered == list(range(ordered[0], ordered[-1] + 1)) and len(ordered) > 2:
        return f"{ordered[0]}..{ordered[-1]}"
    return str(ordered)


def check_label_values(label_map: np.ndarray, scheme: LabelScheme,
                       where: str = "label map") -> None:
    """LabelMapError naming ``where`` and the values of ``label_map`` (H, W) that ``scheme``
    does not define."""
    values, counts = np.unique(label_map, return_counts=True)
    bad = ~np.isin(values, np.fromiter(scheme.labels, dtype=np.int64))
    if bad.any():
        shown = ", ".join(f"{v} x{n}" for v, n in
                          zip(values[bad][:10].tolist(), counts[bad][:10].tolist(), strict=True))
        more = f" and {int(bad.sum()) - 10} more" if bad.sum() > 10 else ""
        raise LabelMapError(
            f"{where}: values {shown}{more} (value x pixel count) are not labels of scheme "
            f"{scheme.name!r}, which defines {_index_list(scheme.labels)}; wrong scheme? "
            "(choose it with cloth_segmentation.scheme)")


def _voc_palette(count: int) -> np.ndarray:
    """(count, 3) uint8: the PASCAL-VOC bit palette (what SCHP writes into its PNGs)."""
    palette = np.zeros((count, 3), dtype=np.uint8)
    for index in range(count):
        code, colour = index, [0, 0, 0]
        for bit in range(8):
            for channel in range(3):
                colour[channel] |= ((code >> channel) & 1) << (7 - bit)
            code >>= 3
        palette[index] = colour
    return palette


def colorize_labels(label_map: np.ndarray, scheme: LabelScheme) -> np.ndarray:
    """(H, W, 3) uint8 preview of a label map, in the scheme's colours (VOC palette if none)."""
    size = max(int(label_map.max(initial=0)), max(scheme.labels)) + 1
    lut = _voc_palette(size)
    for index, colour in (scheme.palette or {}).items():
        lut[index] = colour
    return lut[np.asarray(label_map, dtype=np.int64)]
