"""The GLB's binary side: glTF component and target codes, the binary chunk with its
bufferViews and accessors, and the GLB container itself."""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np

FLOAT, UINT8, UINT32 = 5126, 5121, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


class GlbBuffer:
    """The GLB's binary chunk and the bufferViews / accessors that point into it."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.size = 0
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def add(self, array: np.ndarray, component: int, kind: str, target: int | None = None,
            normalized: bool = False, bounds: bool = False) -> int:
        """Append a C-contiguous array as one bufferView + accessor; returns the accessor."""
        data = np.ascontiguousarray(array).tobytes()
        view: dict[str, Any] = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        pad = (-len(data)) % 4  # every view starts 4-aligned (the widest component here)
        self.chunks.append(data + b"\0" * pad)
        self.size += len(data) + pad
        count = len(array) if kind != "SCALAR" else int(np.asarray(array).size)
        accessor: dict[str, Any] = {"bufferView": len(self.views) - 1, "componentType": component,
                                    "count": count, "type": kind}
        if normalized:
            accessor["normalized"] = True
        if bounds and count:
            flat = np.asarray(array).reshape(count, -1)
            cast = float if component == FLOAT else int
            accessor["min"] = [cast(x) for x in flat.min(0)]
            accessor["max"] = [cast(x) for x in flat.max(0)]
        self.accessors.append(accessor)
        return len(self.accessors) - 1


def glb_container(gltf: dict[str, Any], binary: bytes) -> bytes:
    """The GLB container: header, JSON chunk (space-padded), BIN chunk (zero-padded)."""
    text = json.dumps(gltf, separators=(",", ":"), allow_nan=False).encode("utf-8")
    text += b" " * ((-len(text)) % 4)
    binary += b"\0" * ((-len(binary)) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return (struct.pack("<4sII", b"glTF", 2, total)
            + struct.pack("<I4s", len(text), b"JSON") + text
            + struct.pack("<I4s", len(binary), b"BIN\0") + binary)

