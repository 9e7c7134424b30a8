"""Scan fitting on synthetic scans, in the form of the paper's Table 2 (SMPLicit Sec. 4.3).

    python benchmarks/scan_fitting.py [--scans 12] [--first-seed 20000] [--threads 2]
        [--joint-iterations N] [--json out.json]

Each scan (``smplicit.synth.scans.make_scan``, seed ``first-seed + i``) is a random adult
body in a random pose wearing one upper garment (short or long sleeves) and one lower
garment (short pants, long pants or a skirt), the six pairs in turn; 1 mm noise, holes,
per-point labels. Only points and labels enter the fit; the truth only scores.

Per garment: the mean distance from its scan points to the fitted surface (mm), from the
codes' mesh ("model") and after the surface step ("step"); the same from the noise-free
points ("clean": the 1 mm noise alone puts ~0.8 mm on the noisy figure); the reverse
direction, from the fitted surface (area samples) to the true garment; and seconds per
scan. Seeds >= 20000 are the benchmark's (never used for tuning); tune on seeds < 1000.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PAPER_RANGE_MM = "0.46-0.78"
"""The paper's Table 2 figures for SMPLicit (scan-to-garment, mm) span this range; quoted
from the paper, not re-measured (real scans, their SMPL fits and their own protocol)."""
ROWS = (("upper body", "short sleeves", "upper", "short"),
        ("upper body", "long sleeves", "upper", "long"),
        ("lower body", "short pants", "lower", "short"),
        ("lower body", "long pants", "lower", "long"),
        ("lower body", "skirt", "lower", "skirt"))
PAIRS = [(u, low) for low in ("short", "long", "skirt") for u in ("short", "long")]


def score_scan(model, scan, cfg) -> dict:
    """Fit one synthetic scan and score every garment against the truth."""
    from smplicit.geometry.surfaces import point_to_surface_mm, sample_surface
    from smplicit.scan.fit import fit_scan
    from smplicit.scan.io import Scan
    from smplicit.synth.scans import SCAN_LABELS

    t = time.perf_counter()
    result = fit_scan(model, Scan(scan.points, scan.labels), cfg)
    seconds = time.perf_counter() - t
    out = {"seed": scan.seed, "seconds": seconds, "steps": result.seconds, "garments": {}}
    for g in result.garments:
        truth = next(x for x in scan.garments if x.garment_class == g.garment_class)
        clean = scan.clean_points[scan.labels == SCAN_LABELS.index(g.garment_class)]

        def to_truth(mesh, truth=truth):
            if len(mesh.faces) == 0:
                return float("nan")
            samples = sample_surface(mesh.vertices, mesh.faces, 20000, 0)
            return float(point_to_surface_mm(samples, truth.vertices, truth.faces).mean())

        def from_clean(mesh, clean=clean):
            return float(point_to_surface_mm(clean, mesh.vertices, mesh.faces).mean())

        out["garments"][g.garment_class] = {
            "kind": truth.kind, "start": g.start,
            "model": g.scan_to_model_mm, "step": g.scan_to_surface_step_mm,
            "clean_model": from_clean(g.model_mesh), "clean_step": from_clean(g.mesh),
            "reverse_model": to_truth(g.model_mesh), "reverse_step": to_truth(g.mesh)}
    return out


def _row_values(records: list[dict], part: str, kind: str) -> list[dict]:
    values = []
    for r in records:
        if r["pair"][0 if part == "upper" else 1] != kind:
            continue
        cls = "upper" if part == "upper" else ("skirt" if kind == "skirt" else "pants")
        if cls in r["garments"]:
            values.append(r["garments"][cls] | {"seconds": r["seconds"]})
    return values


def format_table(records: list[dict]) -> str:
    """The Table 2 layout: one row per garment kind, means over its scans."""
    head = ("| garment | kind | scans | scan->garment, model (mm) | scan->garment, after surface "
            "step (mm) | clean->garment, model / step (mm) | garment->truth, model / step (mm) "
            "| s per scan | paper, SMPLicit (mm; quoted, not re-measured) |")
    lines = [head, "|" + "---|" * 10]
    for name, kind_name, part, kind in ROWS:
        v = _row_values(records, part, kind)
        if not v:
            lines.append(f"| {name} | {kind_name} | 0 | | | | | | {PAPER_RANGE_MM} |")
            continue
        def mean(k, v=v):
            return float(np.nanmean([x[k] for x in v]))

        def med(k, v=v):
            return float(np.nanmedian([x[k] for x in v]))

        lines.append(
            f"| {name} | {kind_name} | {len(v)} | {mean('model'):.2f} (median {med('model'):.2f}) "
            f"| {mean('step'):.2f} (median {med('step'):.2f}) "
            f"| {mean('clean_model'):.2f} / {mean('clean_step'):.2f} "
            f"| {mean('reverse_model'):.2f} / {mean('reverse_step'):.2f} "
            f"| {mean('seconds'):.0f} | {PAPER_RANGE_MM} |")
    return "\n".join(lines)


def override(cfg, item: str):
    """cfg with one (nested, dotted) field set from ``FIELD=VALUE`` (VALUE a Python literal)."""
    import ast

    key, sep, value = item.partition("=")
    if not sep:
        raise SystemExit(f"--set: expected FIELD=VALUE, got {item!r}")
    head, _, rest = key.partition(".")
    if head not in {f.name for f in dataclasses.fields(cfg)}:
        raise SystemExit(f"--set: {type(cfg).__name__} has no field {head!r}")
    if rest:
        return dataclasses.replace(cfg, **{head: override(getattr(cfg, head), f"{rest}={value}")})
    return dataclasses.replace(cfg, **{head: ast.literal_eval(value)})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scans", type=int, default=12, help="scans (the six pairs in turn)")
    ap.add_argument("--first-seed", type=int, default=20000,
                    help="benchmark seeds >= 20000; tuning seeds < 1000")
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    ap.add_argument("--joint-iterations", type=int, default=None,
                    help="joint body + code stage iterations (default: ScanFitConfig's)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a ScanFitConfig field, e.g. garment.iterations=120")
    ap.add_argument("--json", type=Path, default=None, help="write every record here")
    args = ap.parse_args(argv)
    if 1000 <= args.first_seed < 20000:
        ap.error("--first-seed: use >= 20000 (benchmark) or < 1000 (tuning)")

    import torch

    from smplicit.body import build_body_model
    from smplicit.core.model import SMPLicit
    from smplicit.scan.fit import ScanFitConfig
    from smplicit.synth.scans import make_scan

    torch.set_num_threads(args.threads)
    body = build_body_model()
    model = SMPLicit(body)
    cfg = ScanFitConfig()
    if args.joint_iterations is not None:
        cfg = dataclasses.replace(cfg, joint=dataclasses.replace(
            cfg.joint, iterations=args.joint_iterations))
    for item in args.set:
        cfg = override(cfg, item)
    records = []
    for i in range(args.scans):
        pair = PAIRS[i % len(PAIRS)]
        scan = make_scan(body, args.first_seed + i, *pair)
        rec = score_scan(model, scan, cfg) | {"pair": pair}
        records.append(rec)
        garments = ", ".join(f"{c} ({g['kind']}) {g['model']:.2f} / {g['step']:.2f} mm"
                             for c, g in rec["garments"].items())
        print(f"seed {scan.seed}: {rec['seconds']:.1f} s; scan->garment model / step: "
              f"{garments}", flush=True)
    print()
    print(format_table(records))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"config": dataclasses.asdict(cfg), "threads":
                                         args.threads, "records": records}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
