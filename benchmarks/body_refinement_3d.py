"""The body refinement judged in 3D: rerun ``body_refinement`` on a finished run's own inputs
(with overrides) and print each person's 3D vertex error to the true body, in mm.

    python benchmarks/body_refinement_3d.py TRUTH RUN [fit.KEY=VALUE ...]

TRUTH is a synthetic set's folder with ``gt/`` (for a ``benchmarks/dev_condition.py`` output:
``OUT/data/truth``), RUN the pipeline's output on it (``OUT/run``). The refinement only sees
the image, so the 2D error it is tuned on cannot tell a limb turned towards the camera from
one in place: this prints the estimate's and the refined body's mean error, the part of it
along the camera's axis, and the head's, hands' and feet's. Development seeds only.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from smplicit.body import build_body_model
from smplicit.body.silhouette_fit import SilhouetteFitConfig
from smplicit.formats.fileio import read_artifact
from smplicit.geometry.camera import Camera
from stages import body_refinement

INPUTS = {"estimated_bodies": "body_registration/estimated_bodies.json",
          "garment_masks": "cloth_segmentation/garment_masks.npz",
          "person_masks": "person_masks/person_masks.npz"}
REGIONS = ("head", "hands", "feet")


def _config(overrides: list[str]) -> body_refinement.BodyRefinementConfig:
    fit = SilhouetteFitConfig()
    types = {f.name: type(getattr(fit, f.name)) for f in fields(fit)}
    values = {}
    for item in overrides:
        key, _, value = item.partition("=")
        key = key.removeprefix("fit.")
        if key not in types:
            raise SystemExit(f"unknown refinement parameter {key!r}; one of {sorted(types)}")
        values[key] = types[key](value)
    return body_refinement.BodyRefinementConfig(fit=replace(fit, **values))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("truth", type=Path)
    ap.add_argument("run", type=Path)
    ap.add_argument("overrides", nargs="*", metavar="fit.KEY=VALUE")
    args = ap.parse_args()
    cfg = _config(args.overrides)
    body = build_body_model()
    regions = {r: body.region_mask(r).numpy() for r in REGIONS}

    def vertices(p: dict) -> np.ndarray:
        t = [torch.tensor(p[k], dtype=torch.float32)[None] for k in ("shape", "pose", "transl")]
        with torch.no_grad():
            return body(*t).vertices[0].numpy()

    rows = []
    for item_dir in sorted(p for p in args.run.iterdir() if (p / INPUTS["person_masks"]).is_file()):
        truth_path = args.truth / "gt" / item_dir.name / "index.json"
        if not truth_path.is_file():
            continue
        inputs = {k: read_artifact(item_dir / v, v.rsplit(".", 1)[1]) for k, v in INPUTS.items()}
        refined = body_refinement.run(inputs, cfg)["bodies"]
        index = json.loads(truth_path.read_text())
        truth = {int(p["id"]): p for p in index["people"]}
        axis = Camera.from_dict(index["camera"]).R_array[2]
        for person in refined["people"]:
            true = truth.get(int(person["id"]))
            if true is None:
                continue
            target = vertices(true)
            estimate = vertices({**person, **person.get("estimate", {})})
            out = vertices(person)
            error = np.linalg.norm(out - target, axis=1) * 1000
            row = {"item": item_dir.name, "person": int(person["id"]),
                   "estimate": float(np.linalg.norm(estimate - target, axis=1).mean() * 1000),
                   "refined": float(error.mean()),
                   "along_axis": float(np.abs((out - target) @ axis).mean() * 1000),
                   **{r: float(error[m].mean()) for r, m in regions.items()}}
            rows.append(row)
            print(" ".join(f"{k} {v:.1f}" if isinstance(v, float) else f"{k} {v}"
                           for k, v in row.items()), flush=True)
    if not rows:
        raise SystemExit(f"no person of {args.run} has ground truth in {args.truth}")
    keys = [k for k in rows[0] if k not in ("item", "person")]
    print(f"mean over {len(rows)} people (mm): "
          + " ".join(f"{k} {np.mean([r[k] for r in rows]):.1f}" for k in keys))


if __name__ == "__main__":
    main()
