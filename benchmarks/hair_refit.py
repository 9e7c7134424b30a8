"""Hair refitted alone on a development run, judged where the input view cannot see it.

    python benchmarks/hair_refit.py OUT [--hair JSON] [--fit JSON] [--each-start]

OUT is a ``benchmarks/dev_condition.py`` output (``OUT/data/truth``, ``OUT/run``). For every
person with true or fitted hair, the hair is fitted again from the run's bodies, masks and
people (the ``fit_garments`` targets) with ``FitConfig`` changed by ``--fit`` (fields) and
``--hair`` (hair's ``per_class`` entry, merged into the default one), meshed and posed as
``mesh_layers`` does (steps 1-4, no outline step), and scored against the true hair: the 3D
chamfer distance (mm) and the hair's IoU seen from the true camera turned 90, 180 and 270
degrees about the person (their true body as the occluder). Hair that is missed, or fitted
where there is none, scores IoU 0. ``--each-start`` also fits every hair from each of its
starting codes alone (no race) and prints each one's final data term beside its chamfer
distance: how well the data term tells the lengths apart. Development seeds only: this is
for tuning.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import smplicit.fitting.person as fitting_person
from smplicit.evaluation.metrics import chamfer_mm
from smplicit.evaluation.scenes.truth import load_truth
from smplicit.fitting import FitConfig, fit_person, start_candidates
from smplicit.formats.label_maps import GarmentMasks
from smplicit.geometry.camera import image_camera
from smplicit.render import RenderMesh, render_index
from stages.common import garment_model, person_bodies
from stages.fit_garments import FitGarmentsConfig, garment_targets
from stages.mesh_layers import MeshLayersConfig, mesh_person

ANGLES = (90, 180, 270)


def hair_config(fit: dict, hair: dict) -> FitConfig:
    base = FitConfig()
    per_class = dict(base.per_class)
    per_class["hair"] = {**per_class.get("hair", {}), **hair}
    return dataclasses.replace(base, per_class=per_class, **fit)


def hair_iou(body, body_faces, true_hair, fit_hair, camera) -> float:
    """IoU of two hair meshes ((V, 3), (F, 3)) seen by ``camera`` in front of ``body``."""
    def pixels(hair):
        meshes = [RenderMesh("body", body, body_faces), RenderMesh("hair", *hair)]
        return render_index(meshes, camera).mesh_index == 1

    a, b = pixels(true_hair), pixels(fit_hair)
    return float((a & b).sum() / max((a | b).sum(), 1))


def fit_hair(model, person, targets, camera, index, k: int, cfg: FitConfig, ml):
    """Person ``k``'s hair fitted and meshed as ``fit_garments`` and ``mesh_layers`` do:
    (the fits, the posed hair mesh (V, 3), (F, 3))."""
    fits, _ = fit_person(model, person.shape, person.posed, targets, camera, index.depth,
                         index.mesh_index == k, cfg)
    garments = [{"class": f.garment_class, **{n: v for n, v in dataclasses.asdict(f).items()
                                              if n != "garment_class"}} for f in fits]
    return fits, mesh_person(model, person, garments, ml).layers["hair"]


@contextlib.contextmanager
def only_start(code):
    """``fit_person`` with ``code`` as a garment's one start (no ranking, no race)."""
    kept = fitting_person.start_candidates
    fitting_person.start_candidates = lambda *args, **kwargs: ([code], False)
    try:
        yield
    finally:
        fitting_person.start_candidates = kept


def score_item(model, item_dir: Path, truth_dir: Path, cfg: FitConfig,
               each_start: bool = False) -> list[dict]:
    fg, ml = FitGarmentsConfig(fit=cfg), MeshLayersConfig()
    bodies = json.loads((item_dir / "body_refinement" / "bodies.json").read_text())
    masks = GarmentMasks.from_npz(dict(np.load(item_dir / "cloth_segmentation" /
                                               "garment_masks.npz")))
    pm = dict(np.load(item_dir / "person_masks" / "person_masks.npz"))
    camera = image_camera(bodies, masks.frame)
    body, people = person_bodies(bodies, fg.body)
    faces = body.faces.numpy()
    index = render_index([RenderMesh(f"p{p.id}", p.posed.vertices[0].numpy(), faces)
                          for p in people], camera)
    ids, owned = [int(i) for i in pm["ids"]], np.asarray(pm["owned"], bool)
    truth = load_truth(truth_dir, item_dir.name, body)
    rows = []
    for k, person in enumerate(people):
        true_person = truth.people.get(person.id)
        true_hair = [g for g in true_person.garments if g.group == "hair"] if true_person else []
        targets = [t for t in garment_targets(masks, owned, ids.index(person.id), cfg)
                   if t.garment_class == "hair"]
        if not true_hair and not targets:
            continue
        row = {"item": item_dir.name, "person": person.id}
        if not targets or not true_hair:
            rows.append({**row, "status": "missed" if true_hair else "extra",
                         **{f"iou{a}": 0.0 for a in ANGLES}})
            continue
        true = (true_hair[0].vertices, true_hair[0].faces)
        if each_start:
            alone = {}
            for code in start_candidates(model, targets[0], cfg.for_class("hair"), 0)[0]:
                with only_start(code):
                    f, mesh = fit_hair(model, person, targets, camera, index, k, cfg, ml)
                alone[code.name] = {"loss": round(f[0].loss, 5), "chamfer_mm": round(
                    chamfer_mm(mesh, true, n_samples=20000).bidirectional_mean, 1)}
            row["each_start"] = alone
        fits, fitted = fit_hair(model, person, targets, camera, index, k, cfg, ml)
        row.update(init=fits[0].init,
                   chamfer_mm=round(chamfer_mm(fitted, true, n_samples=20000)
                                    .bidirectional_mean, 1),
                   lowest_gap_mm=round(1000 * float(fitted[0][:, 1].min() - true[0][:, 1].min())))
        centre = true_person.body_vertices.mean(0)
        for a in ANGLES:
            cam = truth.camera.rotated_about_vertical(centre, a)
            row[f"iou{a}"] = round(hair_iou(true_person.body_vertices, truth.body_faces, true,
                                            fitted, cam), 3)
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--hair", default="{}", help="hair's per_class values, JSON")
    ap.add_argument("--fit", default="{}", help="FitConfig fields, JSON")
    ap.add_argument("--each-start", action="store_true",
                    help="also fit each hair from each start alone")
    args = ap.parse_args()
    cfg = hair_config(json.loads(args.fit), json.loads(args.hair))
    model, _ = garment_model(FitGarmentsConfig().body, FitGarmentsConfig().garments)
    t0, rows = time.perf_counter(), []
    for item_dir in sorted(p for p in (args.out / "run").iterdir()
                           if (p / "body_refinement").is_dir()):
        for row in score_item(model, item_dir, args.out / "data" / "truth", cfg,
                              args.each_start):
            print(row, flush=True)
            rows.append(row)
    fitted = [r for r in rows if "chamfer_mm" in r]
    summary = {f"iou{a}": round(float(np.mean([r[f"iou{a}"] for r in rows])), 3) for a in ANGLES}
    summary.update(chamfer_mm=round(float(np.mean([r["chamfer_mm"] for r in fitted])), 1),
                   lowest_gap_mm=round(float(np.mean([r["lowest_gap_mm"] for r in fitted]))),
                   hairs=len(rows), missed_or_extra=len(rows) - len(fitted),
                   seconds=round(time.perf_counter() - t0))
    print("hair:", cfg.for_class("hair").prior, json.dumps(summary))


if __name__ == "__main__":
    main()
