"""JSON-safe copies of evaluation results, and their atomic write."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, is_dataclass
from pathlib import Path

import numpy as np

__all__ = ["json_safe", "write_json"]


def json_safe(obj):
    """JSON-safe copy: dataclasses to dicts, tuples to lists, NaN/inf to None, numpy scalars
    to Python."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return json_safe(asdict(obj))
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def write_json(path: Path, data) -> None:
    """Atomic JSON write (``name.tmp-XXXX`` in the same folder, then ``os.replace``)."""
    from smplicit.formats.fileio import atomic_write_bytes

    atomic_write_bytes(path, json.dumps(json_safe(data), indent=1).encode())
