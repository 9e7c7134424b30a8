"""``python -m smplicit.cli.evaluate_scenes``: score a pipeline run on synthetic scenes.

    python -m smplicit.cli.evaluate_scenes --data DIR --run OUT [--samples 20000]
        [--align none|translation|similarity] [--missing-mm 100] [--json F]

What is scored and where each part lives is in ``smplicit.evaluation.scenes``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from smplicit.evaluation.scenes.alignment import ALIGNMENTS
from smplicit.evaluation.scenes.bodies import BODY_REGIONS
from smplicit.evaluation.scenes.groups import MISSING_PENALTY_MM
from smplicit.evaluation.scenes.run import evaluate_run

__all__ = ["main"]

DESCRIPTION = "Score a pipeline run on synthetic scenes against their ground truth."


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=DESCRIPTION)
    ap.add_argument("--data", type=Path, required=True, help="native folder with gt/")
    ap.add_argument("--run", type=Path, required=True, help="the pipeline's --out folder")
    ap.add_argument("--samples", type=int, default=20000, help="surface samples per mesh")
    ap.add_argument("--align", choices=ALIGNMENTS, default="none",
                    help="move each fitted person onto its true body first")
    ap.add_argument("--missing-mm", type=float, default=MISSING_PENALTY_MM,
                    help="distance a missing garment counts for in the with-missing mean")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)
    result = evaluate_run(args.data, args.run, args.samples, args.align, args.missing_mm)
    print(f"silhouette IoU: mean {result['mean_iou']} over {result['num_garments_scored_iou']} "
          f"garments; per class {result['mean_iou_per_class']}")
    if result["garments"]:
        per = ", ".join(f"{c} {v:.1f}" for c, v in result["mean_chamfer_mm_per_group"].items()
                        if v is not None)
        print(f"3D distance to the true garments: mean {result['mean_chamfer_mm']:.1f} mm, "
              f"median {result['median_chamfer_mm']:.1f} mm over {len(result['garments'])} "
              f"matched garments ({per}); with the {len(result['missing'])} missing at "
              f"{args.missing_mm:g} mm: {result['mean_chamfer_mm_with_missing']:.1f} mm; "
              f"coverage {result['coverage']:.3f}")
    for m in result["missing"]:
        print(f"  missing: {m['item']} person {m['person']} {m['garment']}")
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
