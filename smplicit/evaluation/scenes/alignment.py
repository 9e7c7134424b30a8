"""Similarity maps, and the one that puts a fitted person onto its truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ALIGNMENTS", "Similarity", "align_person", "camera_change", "icp_similarity",
           "transform_layers", "translation_onto", "umeyama"]

ALIGNMENTS = ("none", "translation", "similarity")


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * rotation @ x + translation`` (world frame, metres)."""

    scale: float
    rotation: np.ndarray
    """(3, 3) float64 rotation."""
    translation: np.ndarray
    """(3,) float64, metres."""

    @classmethod
    def identity(cls) -> Similarity:
        return cls(1.0, np.eye(3), np.zeros(3))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """points (N, 3) -> (N, 3) float32, mapped."""
        p = np.asarray(points, np.float64)
        return (self.scale * p @ self.rotation.T + self.translation).astype(np.float32)

    def then(self, other: Similarity) -> Similarity:
        """This map followed by ``other``."""
        return Similarity(other.scale * self.scale, other.rotation @ self.rotation,
                          other.scale * other.rotation @ self.translation + other.translation)

    def size(self, points: np.ndarray, axis: np.ndarray | None = None) -> dict[str, float]:
        """How large the map is on ``points`` (N, 3): scale, rotation angle (degrees), how far
        it moves their centroid (mm) and, given a unit ``axis`` (3,) (a camera's viewing
        direction), how much of that is along the axis (signed) and across it (mm)."""
        centroid = np.asarray(points, np.float64).mean(0)
        shift = self.apply(centroid[None])[0].astype(np.float64) - centroid
        cos = np.clip((np.trace(self.rotation) - 1.0) / 2.0, -1.0, 1.0)
        out = {"scale": float(self.scale), "rotation_deg": float(np.degrees(np.arccos(cos))),
               "translation_mm": float(np.linalg.norm(shift) * 1000.0)}
        if axis is not None:
            along = float(shift @ axis)
            out["depth_mm"] = along * 1000.0
            out["across_mm"] = float(np.linalg.norm(shift - along * axis) * 1000.0)
        return out


def camera_change(source, target) -> Similarity:
    """The rigid map from the world frame of camera ``source`` to that of ``target`` that
    keeps every point's camera coordinates: the frame change between a run posed in its own
    (assumed) camera and the true one, which is no error of the fit."""
    rot = target.R_array.T @ source.R_array
    return Similarity(1.0, rot, target.R_array.T @ (source.t_array - target.t_array))


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool = True) -> Similarity:
    """The similarity minimising ``sum |S(source_i) - target_i|^2`` (Umeyama 1991).

    source, target: (N, 3) corresponding points, N >= 3, not all on a line.
    """
    src, dst = np.asarray(source, np.float64), np.asarray(target, np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError(f"umeyama: expected two (N >= 3, 3) arrays of one shape, got "
                         f"{src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    u, sing, vt = np.linalg.svd(b.T @ a / len(src))  # cross-covariance target x source
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:  # a reflection fits better: take the rotation
        d[2] = -1.0
    rot = u @ np.diag(d) @ vt
    var = (a ** 2).sum() / len(src)
    scale = float((sing * d).sum() / var) if with_scale else 1.0
    return Similarity(scale, rot, mu_d - scale * rot @ mu_s)


def translation_onto(source: np.ndarray, target: np.ndarray) -> Similarity:
    """The translation by ``mean(target) - mean(source)``; (N, 3) and (M, 3) points."""
    shift = np.asarray(target, np.float64).mean(0) - np.asarray(source, np.float64).mean(0)
    return Similarity(1.0, np.eye(3), shift)


def icp_similarity(source: np.ndarray, target: np.ndarray, iterations: int = 40) -> Similarity:
    """A similarity mapping point cloud ``source`` (N, 3) onto ``target`` (M, 3) without
    correspondences: centroids and RMS radii first, then closest-point Umeyama steps."""
    from scipy.spatial import cKDTree

    src, dst = np.asarray(source, np.float64), np.asarray(target, np.float64)
    radius = lambda p: np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean())
    scale = radius(dst) / max(radius(src), 1e-9)
    sim = Similarity(scale, np.eye(3), dst.mean(0) - scale * src.mean(0))
    tree = cKDTree(dst)
    for _ in range(iterations):
        _, nearest = tree.query(sim.apply(src))
        sim = umeyama(src, dst[nearest])
    return sim


def align_person(fitted: dict, true_body: np.ndarray, true_points: np.ndarray,
                 mode: str) -> Similarity:
    """The map putting one fitted person onto its truth.

    fitted: the person's layers {layer: (vertices (V, 3), faces)}, with ``body``.
    true_body: (V', 3) the true body's vertices; true_points: (P, 3) true body and garment
    vertices, for the correspondence-free fallback when V != V' (another body model).
    mode: one of ``ALIGNMENTS``.
    """
    if mode not in ALIGNMENTS:
        raise ValueError(f"alignment must be one of {ALIGNMENTS}, got {mode!r}")
    body = fitted["body"][0]
    if mode == "none":
        return Similarity.identity()
    if mode == "translation":
        return translation_onto(body, true_body)
    if len(body) == len(true_body):
        return umeyama(body, true_body)
    points = np.concatenate([v for v, f in fitted.values() if len(f)])
    return icp_similarity(points[:: max(1, len(points) // 20000)],
                          true_points[:: max(1, len(true_points) // 20000)])


def transform_layers(layers: dict, sim: Similarity) -> dict:
    """A person's layers {layer: (vertices, faces)} mapped by ``sim``."""
    return {name: (sim.apply(v) if len(v) else v, f) for name, (v, f) in layers.items()}
