"""Reading scans for ``scan.fit``: PLY, OBJ or NPZ points, per-point labels, 3D joints.

Formats:
- ``.npz``: ``points`` (N, 3) metres, optionally ``labels`` (N,) ints and ``normals`` (N, 3);
- ``.ply`` / ``.obj``: a point cloud or a mesh; its vertices are the points (a scanner's mesh
  is dense), its vertex normals the normals where it has faces; a PLY vertex property
  ``label`` (or ``labels``) gives the labels;
- labels apart: ``.npy`` (N,) or ``.txt`` (N whitespace-separated ints);
- joints: ``.npy``, ``.txt`` or ``.json`` (24, 3) metres in the SMPL joint order, a row of
  NaN for a joint not given.

Label ids are ``synth.scans.SCAN_LABELS``: 0 skin, 1 upper, 2 coat, 3 pants, 4 skirt,
5 hair, 6 shoes, -1 unlabelled. Points are in the world frame of ``docs/conventions.md``
(Y up, metres).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smplicit.body.joints import NUM_JOINTS
from smplicit.synth.scans import SCAN_LABELS

SCAN_SUFFIXES = (".npz", ".ply", ".obj")


@dataclass(frozen=True, eq=False)
class Scan:
    """Points of one scanned person, with what the file says about them."""

    points: np.ndarray
    """(N, 3) float32 world metres."""
    labels: np.ndarray | None = None
    """(N,) int64 ids into ``SCAN_LABELS`` (-1 unlabelled), or None: no labels at all."""
    normals: np.ndarray | None = None
    """(N, 3) float32 unit normals (either sign), or None: estimated by the fit."""
    source: str = ""
    """Where it was read from (for messages)."""

    def __post_init__(self):
        check_points(self.points, self.source or "scan")
        n = len(self.points)
        if self.labels is not None:
            check_labels(self.labels, n, self.source or "scan")
        if self.normals is not None and np.shape(self.normals) != (n, 3):
            raise ValueError(f"{self.source or 'scan'}: normals must be ({n}, 3), got "
                             f"{np.shape(self.normals)}")


def check_points(points: np.ndarray, where: str) -> None:
    """Points must be a finite (N, 3) array with N >= 100."""
    if np.ndim(points) != 2 or np.shape(points)[1] != 3:
        raise ValueError(f"{where}: points must be (N, 3), got {np.shape(points)}")
    if len(points) < 100:
        raise ValueError(f"{where}: a scan needs at least 100 points, got {len(points)}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"{where}: points contain NaN or inf")


def check_labels(labels: np.ndarray, n: int, where: str) -> None:
    """Labels must be (n,) ints in -1 .. len(SCAN_LABELS) - 1."""
    if np.shape(labels) != (n,):
        raise ValueError(f"{where}: labels must be one per point ({n},), got {np.shape(labels)}")
    if not np.issubdtype(np.asarray(labels).dtype, np.integer):
        raise ValueError(f"{where}: labels must be integers, got {np.asarray(labels).dtype}")
    bad = np.setdiff1d(np.unique(labels), np.arange(-1, len(SCAN_LABELS)))
    if len(bad):
        known = ", ".join(f"{i} {n}" for i, n in enumerate(SCAN_LABELS))
        raise ValueError(f"{where}: unknown label ids {bad[:8].tolist()}; expected -1 "
                         f"(unlabelled) or {known}")


def load_scan(path: str | Path, labels: str | Path | None = None) -> Scan:
    """Read a scan file (``SCAN_SUFFIXES``) and, optionally, a labels file that replaces
    the labels the scan file carries."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: scan file not found")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        points, own_labels, normals = _read_npz(path)
    elif suffix in (".ply", ".obj"):
        points, own_labels, normals = _read_mesh(path)
    else:
        raise ValueError(f"{path}: unsupported scan format {suffix or '(none)'}; expected "
                         f"{', '.join(SCAN_SUFFIXES)}")
    check_points(points, str(path))
    if labels is not None:
        own_labels = load_labels(labels, len(points))
    return Scan(points.astype(np.float32), own_labels,
                None if normals is None else normals.astype(np.float32), str(path))


def _read_npz(path: Path):
    try:
        data = np.load(path, allow_pickle=False)
        arrays = {k: data[k] for k in data.files}
    except Exception as exc:
        raise ValueError(f"{path}: not a readable .npz file ({exc})") from exc
    if "points" not in arrays:
        raise ValueError(f"{path}: expected an array 'points' (N, 3); found "
                         f"{', '.join(arrays) or 'no arrays'}")
    points = np.asarray(arrays["points"], dtype=np.float64)
    check_points(points, str(path))
    labels = arrays.get("labels")
    if labels is not None:
        labels = np.asarray(labels)
        check_labels(labels, len(points), f"{path} (array 'labels')")
        labels = labels.astype(np.int64)
    return points, labels, arrays.get("normals")


def _read_mesh(path: Path):
    import trimesh

    try:
        loaded = trimesh.load(path, process=False)
    except Exception as exc:
        raise ValueError(f"{path}: not a readable {path.suffix[1:].upper()} file ({exc})") from exc
    if isinstance(loaded, trimesh.Scene):
        geoms = list(loaded.geometry.values())
        if len(geoms) != 1:
            raise ValueError(f"{path}: expected one mesh or point cloud, found {len(geoms)}")
        loaded = geoms[0]
    points = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if points.ndim != 2 or len(points) == 0:
        raise ValueError(f"{path}: no vertices found")
    normals = None
    if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces):
        normals = np.asarray(loaded.vertex_normals, dtype=np.float64)
    labels = None
    raw = getattr(loaded, "metadata", {}).get("_ply_raw", {}).get("vertex", {}).get("data")
    if raw is not None and raw.dtype.names:
        name = next((n for n in ("label", "labels") if n in raw.dtype.names), None)
        if name is not None:
            labels = np.asarray(raw[name]).reshape(-1).astype(np.int64)
            check_labels(labels, len(points), f"{path} (vertex property {name!r})")
    return points, labels, normals


def load_labels(path: str | Path, n: int) -> np.ndarray:
    """(n,) int64 labels from a ``.npy`` or ``.txt`` file."""
    labels = _read_array_file(path, "labels", {".npy": _read_npy, ".txt": _read_int_text})
    labels = np.asarray(labels).reshape(-1) if np.ndim(labels) == 2 and 1 in np.shape(labels) \
        else np.asarray(labels)
    check_labels(labels, n, str(path))
    return labels.astype(np.int64)


def load_joints(path: str | Path) -> np.ndarray:
    """(24, 3) float32 joints (NaN rows: not given) from ``.npy``, ``.txt`` or ``.json``."""
    joints = _read_array_file(path, "joints", {
        ".npy": _read_npy,
        ".txt": lambda p: np.loadtxt(p, dtype=np.float64, ndmin=2),
        ".json": _read_joints_json,
    })
    joints = np.asarray(joints, dtype=np.float64)
    if joints.shape != (NUM_JOINTS, 3):
        raise ValueError(f"{path}: joints must be ({NUM_JOINTS}, 3) in the SMPL joint order, "
                         f"got {joints.shape}")
    if not np.isfinite(joints).all(1).any():
        raise ValueError(f"{path}: no joint has finite coordinates")
    return joints.astype(np.float32)


def _read_array_file(path: str | Path, what: str,
                     readers: dict[str, Callable[[Path], np.ndarray]]) -> np.ndarray:
    """The array a ``what`` file holds, read by the reader of its suffix; every error names
    the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: {what} file not found")
    suffix = path.suffix.lower()
    try:
        if suffix not in readers:
            raise ValueError(f"unsupported format {suffix or '(none)'}; expected "
                             f"{', '.join(readers)}")
        return readers[suffix](path)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path}: not a {what} file ({exc})") from exc


def _read_npy(path: Path) -> np.ndarray:
    return np.load(path, allow_pickle=False)


def _read_int_text(path: Path) -> np.ndarray:
    """Whitespace-separated integers (written as floats or ints) -> int64."""
    values = np.loadtxt(path, dtype=np.float64, ndmin=1)
    if not np.all(values == np.round(values)):
        raise ValueError("values are not integers")
    return values.astype(np.int64)


def _read_joints_json(path: Path) -> np.ndarray:
    """A list of 24 [x, y, z] (null: not given), bare or under ``joints``."""
    joints = json.loads(path.read_text())
    joints = joints.get("joints", joints) if isinstance(joints, dict) else joints
    return np.array([[np.nan] * 3 if j is None else j for j in joints], np.float64)
