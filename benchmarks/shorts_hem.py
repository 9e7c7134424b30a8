"""Shorts in a benchmark run: the pants IoU and how far the fitted hem lies from the true one.

    python benchmarks/shorts_hem.py BENCH_OUT [--suite standard] [--condition asreal ...]

BENCH_OUT is ``python -m smplicit.cli.benchmark``'s ``--out`` after a run, or a
``benchmarks/dev_condition.py`` OUT (its one condition). For every true
person whose pants are shorts (``synth.garment_params.garment_kind``), in each condition
asked: the pants IoU from the input camera against the true garments (the run's
``results.json``, the benchmark's own figure) and the hem error. A hem is read per leg on
the true body's rest pose, so that a bent knee does not move it: each pants vertex takes
its nearest body vertex (fitted pants: the fitted body, true pants: the true body; both
Anny, so a vertex index means the same point), and the leg's hem is the lowest rest height
of those vertices on that leg. The error is the mean over both legs of |fitted - true|, cm;
a person without fitted pants counts as missing. The fitted people are placed as the
benchmark places them (its alignment of the condition).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def hem_heights(pants: np.ndarray, body_posed: np.ndarray, rest: np.ndarray,
                legs: np.ndarray) -> tuple[float, float]:
    """(left, right) lowest rest heights (m) of the leg vertices nearest the pants vertices
    (V, 3); body_posed (B, 3) the body the pants were posed on, rest (B, 3) the rest body,
    legs (B,) bool; nan for a leg no pants vertex is near."""
    from scipy.spatial import cKDTree

    _, j = cKDTree(body_posed).query(pants, workers=1)
    j = j[legs[j]]
    out = []
    for side in (rest[j, 0] > 0, rest[j, 0] <= 0):
        out.append(float(rest[j[side], 1].min()) if side.any() else float("nan"))
    return out[0], out[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bench", type=Path)
    ap.add_argument("--suite", default="standard")
    ap.add_argument("--condition", nargs="*", default=["asreal"])
    args = ap.parse_args()

    import torch

    from smplicit.benchmark.suites import SUITES
    from smplicit.body import build_body_model
    from smplicit.evaluation.scenes.matching import evaluate_item
    from smplicit.evaluation.scenes.run import items_of
    from smplicit.synth.garment_params import PARAMS_OF_CLUSTER, garment_kind

    body = build_body_model()
    legs = body.region_mask(("legs",)).numpy()
    from smplicit.synth.poses import ACTION_LEG_STYLES

    dev = (args.bench / "entry.json").exists()
    if dev:  # a dev_condition.py output: one condition, its entry at the top
        entry = json.loads((args.bench / "entry.json").read_text())
        args.condition = args.condition[:1]
        results = {"conditions": {args.condition[0]: entry}}
    else:
        results = json.loads((args.bench / "results.json").read_text())
    for cond in args.condition:
        spec = SUITES[args.suite].condition(cond)
        root = args.bench if dev else args.bench / cond
        data, run = root / "data" / "truth", root / "run"
        iou = {(v["item"], v["person"]): v["iou"]
               for v in results["conditions"][cond]["views"]["input_truth"]
               if v["group"] == "pants"}
        rows = []
        for item in items_of(data):
            index = json.loads((data / "gt" / item / "index.json").read_text())
            shorts = [p for p in index["people"] for g in p["garments"] if g["slot"] == "pants"
                      and garment_kind(PARAMS_OF_CLUSTER["pants"](**g["params"])) == "shorts"]
            if not shorts:
                continue
            ev = evaluate_item(data, run, item, body, spec.alignment, samples=2000)
            truth = ev.truth.people
            for p in shorts:
                pid = int(p["id"])
                shape = torch.tensor([p["shape"]], dtype=torch.float32)
                with torch.no_grad():
                    rest = body.rest(shape).vertices[0].numpy()
                true_pants = next(g for g in truth[pid].garments if g.slot == "pants")
                h_true = hem_heights(true_pants.vertices, truth[pid].body_vertices, rest, legs)
                hem = None
                if pid in ev.transforms and "pants" in ev.aligned(pid):
                    moved = ev.aligned(pid)
                    h_fit = hem_heights(moved["pants"][0], moved["body"][0], rest, legs)
                    hem = float(np.nanmean(np.abs(np.subtract(h_fit, h_true)))) * 100
                action = (ACTION_LEG_STYLES[int(item.rsplit("_", 1)[1]) % 3]
                          if spec.scene.action_shorts and pid == 1 else "")
                rows.append((item, pid, iou.get((item, pid)), hem, action))
        print(f"{cond}: {len(rows)} people in shorts")
        for item, pid, i, hem, action in rows:
            print(f"  {item} person {pid}{f' ({action})' if action else ''}: pants IoU "
                  f"{'-' if i is None else f'{i:.3f}'}, hem "
                  f"{'missing' if hem is None else f'{hem:.1f} cm off'}")
        if rows:
            ious = [r[2] or 0.0 for r in rows]
            hems = [r[3] for r in rows if r[3] is not None]
            print(f"  mean pants IoU {np.mean(ious):.3f} (a missing one counts 0); hem "
                  f"{np.mean(hems):.1f} cm mean, {np.max(hems):.1f} worst, "
                  f"{sum(h <= 3.0 for h in hems)}/{len(rows)} within 3 cm")
    return 0



if __name__ == "__main__":
    raise SystemExit(main())
