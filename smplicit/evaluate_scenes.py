"""Score a pipeline run on synthetic scenes against their ground truth.

    python -m smplicit.evaluate_scenes --data DIR --run OUT [--samples 20000] [--json F]

``DIR`` is a native-layout folder written by ``smplicit.synth.scenes`` (its ``gt/NAME/
index.json`` rebuilds every true posed garment exactly), ``OUT`` the pipeline's output for
it. Reported, per garment class and overall:

- silhouette IoU of the re-rendered garments against the input segmentation (the
  ``render_check`` figures of ``OUT/summary.json``);
- 3D: bidirectional mean surface distance (mm, ``metrics.chamfer_mm``) between each fitted
  posed garment (``OUT/<image>/mesh_layers/layered_meshes.npz``, world frame of the image's
  camera) and the true one of the same person and class. Native body estimates share the
  true camera, so the frames agree; a garment the pipeline did not mesh is counted as
  missing, not scored;
- bodies: mean 2D error (pixels) of the body vertices, estimate and refined
  (``OUT/<image>/body_refinement/bodies.json``), against the true bodies projected with the
  same camera; overall and for the head, hands and feet.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from smplicit.metrics import chamfer_mm

__all__ = ["evaluate_run", "main"]


def _layered(run: Path, item: str) -> dict:
    from pipeline.artifacts import read_artifact
    from stages.mesh_export import layered_from_npz

    path = run / item / "mesh_layers" / "layered_meshes.npz"
    if not path.is_file():
        return {}
    return layered_from_npz(read_artifact(path, "npz"))


BODY_REGIONS = {"all": None, "head": "head", "hands": "hands", "feet": "feet"}


def body_errors(data: Path, run: Path, body) -> dict:
    """Mean 2D vertex error (px) of the estimated and the refined bodies of a run."""
    import torch

    from smplicit.camera import project_points
    from stages.common import image_camera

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
        truth = {int(p["id"]): p for p in json.loads(truth_path.read_text())["people"]}
        bodies = json.loads(path.read_text())
        camera = image_camera(bodies)
        for person in bodies["people"]:
            true = truth.get(int(person["id"]))
            if true is None:
                continue
            target = uv(true["shape"], true["pose"], true["transl"], camera)
            estimate = person.get("estimate", person)
            for kind, p in (("estimate", estimate), ("refined", person)):
                err = (uv(person["shape"], p["pose"], p["transl"], camera) - target).norm(dim=-1)
                for k, m in masks.items():
                    errors[kind][k].append(float((err if m is None else err[m]).mean()))
    return {kind: {k: float(np.mean(v)) if v else None for k, v in per.items()}
            for kind, per in errors.items()}


def evaluate_run(data: Path, run: Path, samples: int = 20000) -> dict:
    """Figures of one run (see the module doc)."""
    from smplicit.body import build_body_model
    from smplicit.synth.scenes import rebuild_gt_meshes

    body = build_body_model()
    summary = json.loads((run / "summary.json").read_text())
    rows, missing = [], []
    for index_path in sorted((data / "gt").glob("*/index.json")):
        item = index_path.parent.name
        truth = rebuild_gt_meshes(json.loads(index_path.read_text()), body)
        fitted = _layered(run, item)
        for person, garments in truth.items():
            for slot, _, vertices, faces in garments:
                mesh = fitted.get(person, {}).get(slot)
                if mesh is None or len(mesh[1]) == 0:
                    missing.append({"item": item, "person": person, "garment": slot})
                    continue
                ch = chamfer_mm(mesh, (vertices, faces), n_samples=samples, seed=person)
                rows.append({"item": item, "person": person, "garment": slot,
                             "chamfer_mm": ch.bidirectional_mean,
                             "fit_to_true_mm": ch.a_to_b_mean, "true_to_fit_mm": ch.b_to_a_mean})
    classes = sorted({r["garment"] for r in rows})
    per_class = {c: float(np.mean([r["chamfer_mm"] for r in rows if r["garment"] == c]))
                 for c in classes}
    return {"mean_iou": summary.get("mean_iou"),
            "mean_iou_per_class": summary.get("mean_iou_per_class"),
            "num_garments_scored_iou": summary.get("num_garments"),
            "mean_chamfer_mm": float(np.mean([r["chamfer_mm"] for r in rows])) if rows else None,
            "median_chamfer_mm": (float(np.median([r["chamfer_mm"] for r in rows])) if rows
                                  else None),
            "mean_chamfer_mm_per_class": per_class, "garments": rows, "missing": missing,
            "body_2d_error_px": body_errors(data, run, body)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="native folder with gt/")
    ap.add_argument("--run", type=Path, required=True, help="the pipeline's --out folder")
    ap.add_argument("--samples", type=int, default=20000, help="surface samples per mesh")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)
    result = evaluate_run(args.data, args.run, args.samples)
    print(f"silhouette IoU: mean {result['mean_iou']} over {result['num_garments_scored_iou']} "
          f"garments; per class {result['mean_iou_per_class']}")
    per = ", ".join(f"{c} {v:.1f}" for c, v in result["mean_chamfer_mm_per_class"].items())
    print(f"3D distance to the true garments: mean {result['mean_chamfer_mm']:.1f} mm, median "
          f"{result['median_chamfer_mm']:.1f} mm over {len(result['garments'])} garments "
          f"({per}); not meshed: {len(result['missing'])}")
    bodies = result["body_2d_error_px"]
    if bodies["refined"]["all"] is not None:
        print("body vertices, mean 2D error to the true bodies (px), estimate -> refined: "
              + ", ".join(f"{k} {bodies['estimate'][k]:.2f} -> {bodies['refined'][k]:.2f}"
                          for k in BODY_REGIONS))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
