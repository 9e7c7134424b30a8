"""The true camera, bodies and garments of a scene, and what the run wrote for it."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smplicit.evaluation.scenes.groups import GROUP_OF

__all__ = ["ItemTruth", "TrueGarment", "TruePerson", "load_fitted", "load_truth", "run_camera",
           "truth_from_index"]


@dataclass(frozen=True)
class TrueGarment:
    """One true posed garment of a scene."""

    slot: str
    cluster: str
    vertices: np.ndarray
    """(V, 3) float32, world frame of the true camera, metres."""
    faces: np.ndarray
    """(F, 3) int."""

    @property
    def group(self) -> str:
        return GROUP_OF[self.slot]


@dataclass
class TruePerson:
    id: int
    body_vertices: np.ndarray
    """(V, 3) float32 posed true body, world frame."""
    garments: list[TrueGarment]


@dataclass
class ItemTruth:
    """Everything true about one image."""

    item: str
    camera: object
    """The true ``Camera``."""
    body_faces: np.ndarray
    people: dict[int, TruePerson]


def load_truth(data: Path, item: str, body) -> ItemTruth:
    """The true camera, bodies and garments of ``data/gt/<item>/index.json``."""
    path = data / "gt" / item / "index.json"
    try:
        index = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read the ground truth ({exc})") from exc
    return truth_from_index(index, item, body)


def truth_from_index(index: dict, item: str, body) -> ItemTruth:
    """The true camera, bodies and garments of a scene's ``gt/<item>/index.json``, as read
    (``smplicit.synth.scenes.write_scene`` writes it; ``body`` is the model it was made with)."""
    import torch

    from smplicit.geometry.camera import Camera
    from smplicit.synth.scenes import rebuild_gt_meshes

    garments = rebuild_gt_meshes(index, body)
    people = {}
    for p in index["people"]:
        t = [torch.tensor([p[k]], dtype=torch.float32) for k in ("shape", "pose", "transl")]
        with torch.no_grad():
            verts = body(*t).vertices[0].numpy().astype(np.float32)
        people[int(p["id"])] = TruePerson(int(p["id"]), verts, [
            TrueGarment(slot, cluster, np.asarray(v, np.float32), np.asarray(f))
            for slot, cluster, v, f in garments[p["id"]]])
    return ItemTruth(item, Camera.from_dict(index["camera"]), body.faces.numpy(), people)


def load_fitted(run: Path, item: str) -> dict:
    """The run's ``Layered`` meshes of ``item`` ({} when it has none)."""
    from smplicit.formats.fileio import read_artifact
    from smplicit.formats.layered import layered_from_npz

    path = run / item / "mesh_layers" / "layered_meshes.npz"
    if not path.is_file():
        return {}
    return layered_from_npz(read_artifact(path, "npz"))


def run_camera(run: Path, item: str):
    """The camera the run posed ``item``'s people in (None when its bodies are missing)."""
    from smplicit.geometry.camera import image_camera

    path = run / item / "body_refinement" / "bodies.json"
    if not path.is_file():
        return None
    return image_camera(json.loads(path.read_text()))
