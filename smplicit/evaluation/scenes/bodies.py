"""2D vertex errors of a run's estimated and refined bodies against the true ones."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["BODY_REGIONS", "body_errors"]


BODY_REGIONS = {"all": None, "head": "head", "hands": "hands", "feet": "feet"}


def body_errors(data: Path, run: Path, body) -> dict:
    """Mean 2D vertex error (px) of the estimated and the refined bodies of a run: each
    projected with the run's camera, the true bodies with the true camera."""
    import torch

    from smplicit.geometry.camera import Camera, image_camera, project_points

    masks = {k: None if r is None else body.region_mask(r) for k, r in BODY_REGIONS.items()}
    errors: dict[str, dict[str, list[float]]] = {"estimate": {k: [] for k in masks},
                                                 "refined": {k: [] for k in masks}}

    def uv(shape, pose, transl, camera):
        t = [torch.tensor(x, dtype=torch.float32)[None] for x in (shape, pose, transl)]
        with torch.no_grad():
            return project_points(body(*t).vertices, camera)[0][0]

    for path in sorted(run.glob("*/body_refinement/bodies.json")):
        item = path.parts[-3]
        truth_path = data / "gt" / item / "index.json"
        if not truth_path.is_file():
            continue
        index = json.loads(truth_path.read_text())
        truth = {int(p["id"]): p for p in index["people"]}
        true_camera = Camera.from_dict(index["camera"])
        bodies = json.loads(path.read_text())
        camera = image_camera(bodies)
        for person in bodies["people"]:
            true = truth.get(int(person["id"]))
            if true is None:
                continue
            target = uv(true["shape"], true["pose"], true["transl"], true_camera)
            estimate = person.get("estimate", person)
            for kind, p in (("estimate", estimate), ("refined", person)):
                err = (uv(person["shape"], p["pose"], p["transl"], camera) - target).norm(dim=-1)
                for k, m in masks.items():
                    errors[kind][k].append(float((err if m is None else err[m]).mean()))
    return {kind: {k: float(np.mean(v)) if v else None for k, v in per.items()}
            for kind, per in errors.items()}
