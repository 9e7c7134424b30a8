"""Tune the scan fit's surface step without refitting: fit once, then sweep the step.

    python benchmarks/scan_surface_step.py fit CACHE [--scans 12] [--first-seed 100] [--set ...]
    python benchmarks/scan_surface_step.py sweep CACHE [--set FIELD=VALUE[,FIELD=VALUE]] ...

``fit`` (``--set FIELD=VALUE`` of ``ScanFitConfig`` as ``scan_fitting.py``, ``--only
SEED ...``, ``--unlabelled``) fits synthetic scans (``benchmarks/scan_fitting.py``'s pairs and seeds rule: tune on
seeds < 1000) with the surface step off and keeps, per garment, the codes' posed mesh, the
points the step pulls towards, all of the garment's scan points, their noise-free copies and
the true garment (``CACHE/seed<S>.npz``). ``sweep`` runs ``scan.surface.surface_step`` on
those meshes under the default ``SurfaceStepConfig`` and each ``--set`` variant (one
variant per ``--set``, its fields comma-separated) and prints per garment kind the means of
the three distances of ``scan_fitting.py``: scan -> garment, clean -> garment and
garment -> truth (mm). The step is the fit's last stage, so these are the figures the full
benchmark would give with that step.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scan_fitting import PAIRS


def fit(cache: Path, scans: int, first_seed: int, sets: list[str], only: list[int],
        unlabelled: bool = False) -> None:
    import torch

    from smplicit.body import build_body_model
    from smplicit.core.model import SMPLicit
    from smplicit.scan.fit import ScanFitConfig, fit_scan
    from smplicit.scan.io import Scan
    from smplicit.synth.scans import SCAN_LABELS, make_scan

    torch.set_num_threads(2)
    body = build_body_model()
    model = SMPLicit(body)
    from scan_fitting import override

    cfg = ScanFitConfig()
    for item in sets:
        cfg = override(cfg, item)
    cfg = dataclasses.replace(cfg, surface=dataclasses.replace(cfg.surface, enabled=False))
    cache.mkdir(parents=True, exist_ok=True)
    captured = {}
    import smplicit.scan.fit as fit_mod

    finish = fit_mod._finish

    def keep(scan_points, garment_class, outfit, cfg_, seconds):  # the step's inputs
        gp = outfit.points[garment_class]
        captured[garment_class] = (gp.points, gp.normals, gp.spacing)
        return finish(scan_points, garment_class, outfit, cfg_, seconds)

    fit_mod._finish = keep
    for i in range(scans):
        pair = PAIRS[i % len(PAIRS)]
        if only and first_seed + i not in only:
            continue
        scan = make_scan(body, first_seed + i, *pair)
        captured.clear()
        t = time.perf_counter()
        result = fit_scan(model, Scan(scan.points, None if unlabelled else scan.labels), cfg)
        arrays = {}
        for g in result.garments:
            c = g.garment_class
            truth = next((x for x in scan.garments if x.garment_class == c), None)
            if truth is None:  # unlabelled: a class the scan does not wear
                print(f"seed {scan.seed}: {c} fitted, not worn (left out)")
                continue
            mask = scan.labels == SCAN_LABELS.index(c)
            gp_points, gp_normals, spacing = captured[c]
            arrays |= {f"{c}/kind": np.array(truth.kind), f"{c}/vertices": g.model_mesh.vertices,
                       f"{c}/faces": g.model_mesh.faces, f"{c}/pull_points": gp_points,
                       f"{c}/pull_normals": gp_normals, f"{c}/spacing": np.array(spacing),
                       f"{c}/scan": scan.points[mask], f"{c}/clean": scan.clean_points[mask],
                       f"{c}/truth_vertices": truth.vertices, f"{c}/truth_faces": truth.faces}
        np.savez_compressed(cache / f"seed{scan.seed}.npz", pair=np.array(pair), **arrays)
        print(f"seed {scan.seed} {pair}: {time.perf_counter() - t:.0f} s", flush=True)


def _variant(text: str):
    from smplicit.scan.surface import SurfaceStepConfig

    cfg = SurfaceStepConfig()
    for item in filter(None, text.split(",")):
        key, _, value = item.partition("=")
        cfg = dataclasses.replace(cfg, **{key.strip(): ast.literal_eval(value)})
    return cfg


def sweep(cache: Path, variants: list[str]) -> None:
    from scipy.spatial import cKDTree

    from smplicit.geometry.surfaces import point_to_surface_mm, sample_surface
    from smplicit.scan.surface import surface_step
    from smplicit.scan.targets import GarmentPoints

    files = sorted(cache.glob("seed*.npz"))
    data = []
    for f in files:
        with np.load(f) as z:
            d = {k: z[k] for k in z.files}
        classes = sorted({k.split("/")[0] for k in d if "/" in k})
        for c in classes:
            pts = d[f"{c}/pull_points"]
            gp = GarmentPoints(pts, d[f"{c}/pull_normals"], float(d[f"{c}/spacing"]),
                               cKDTree(pts), cKDTree(pts[:1]), pts[:1])
            kind = "skirt" if c == "skirt" else f"{'upper' if c == 'upper' else 'pants'} "\
                f"{d[f'{c}/kind']}"
            data.append((f.stem, kind, d, c, gp))
    for text in ["", *variants]:
        cfg = _variant(text)
        t = time.perf_counter()
        rows: dict[str, list[tuple[float, float, float]]] = {}
        for _, kind, d, c, gp in data:
            faces = d[f"{c}/faces"]
            if cfg.enabled:
                verts = surface_step(d[f"{c}/vertices"], faces, gp, cfg)
            else:
                verts = d[f"{c}/vertices"]
            samples = sample_surface(verts, faces, 20000, 0)
            rows.setdefault(kind, []).append((
                float(point_to_surface_mm(d[f"{c}/scan"], verts, faces).mean()),
                float(point_to_surface_mm(d[f"{c}/clean"], verts, faces).mean()),
                float(point_to_surface_mm(samples, d[f"{c}/truth_vertices"],
                                          d[f"{c}/truth_faces"]).mean())))
        print(f"\n{text or 'default'} ({time.perf_counter() - t:.0f} s)")
        print(f"{'kind':<14} {'n':>2} {'scan mean':>9} {'median':>7} {'clean':>6} {'truth':>6}")
        every = []
        for kind, vals in sorted(rows.items()):
            v = np.array(vals)
            every.append(v)
            print(f"{kind:<14} {len(v):2d} {v[:, 0].mean():9.3f} {np.median(v[:, 0]):7.3f} "
                  f"{v[:, 1].mean():6.3f} {v[:, 2].mean():6.2f}")
        v = np.concatenate(every)
        print(f"{'all':<14} {len(v):2d} {v[:, 0].mean():9.3f} {np.median(v[:, 0]):7.3f} "
              f"{v[:, 1].mean():6.3f} {v[:, 2].mean():6.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("command", choices=("fit", "sweep"))
    ap.add_argument("cache", type=Path)
    ap.add_argument("--scans", type=int, default=12)
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE[,...]",
                    help="fit: a ScanFitConfig field (as scan_fitting.py); sweep: a variant "
                         "of SurfaceStepConfig")
    ap.add_argument("--only", type=int, nargs="*", default=[], help="fit: only these seeds")
    ap.add_argument("--unlabelled", action="store_true",
                    help="fit: without the scans' labels (the fit assigns them; the scores "
                         "still use the true garments' points)")
    args = ap.parse_args()
    if args.command == "fit":
        if args.first_seed >= 1000:
            ap.error("--first-seed: tune on seeds < 1000")
        fit(args.cache, args.scans, args.first_seed, args.set, args.only, args.unlabelled)
    else:
        sweep(args.cache, args.set)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
