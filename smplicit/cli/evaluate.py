"""``python -m smplicit.cli.evaluate``: evaluate trained garment clusters on held-out garments.

    python -m smplicit.cli.evaluate --cluster upper [--weights smplicit/weights/upper.pt] [--n 8]
        [--seed 1000] [--out runs/eval_upper] [--resolutions 128,256] [--samples 40]
        [--fixed-samples]
    python -m smplicit.cli.evaluate --cluster all --out runs/eval_all
    python -m smplicit.cli.evaluate --prototypes-png docs/img/prototypes_learned.png

What is measured and where each part lives is in ``smplicit.evaluation``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from smplicit.core.clusters import CLUSTERS
from smplicit.core.model import SMPLicit
from smplicit.evaluation.cluster import evaluate_cluster
from smplicit.evaluation.config import MIN_HELD_OUT_SEED, EvalConfig
from smplicit.evaluation.json_io import write_json
from smplicit.evaluation.prototypes import render_prototypes
from smplicit.evaluation.table import format_table

__all__ = ["main"]


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(x) for x in text.split(",") if x)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description="Evaluate trained garment clusters on held-out "
                                 "procedural garments.")
    ap.add_argument("--cluster", default=None,
                    help="upper, pants, skirt, hair, shoes, a comma list, or 'all' (available)")
    ap.add_argument("--weights", type=Path, default=None,
                    help="weights file (one cluster only); default smplicit/weights/<cluster>.pt")
    ap.add_argument("--weights-dir", type=Path, default=None, help="default smplicit/weights")
    ap.add_argument("--n", type=int, default=EvalConfig.n_garments, help="held-out garments")
    ap.add_argument("--seed", type=int, default=EvalConfig.seed)
    ap.add_argument("--fit-steps", type=int, default=EvalConfig.fit_steps)
    ap.add_argument("--resolutions", type=_ints, default=EvalConfig.resolutions,
                    help="meshing resolutions of (a), e.g. 128,256")
    ap.add_argument("--samples", type=int, default=EvalConfig.n_samples,
                    help="random codes of (b); 0 skips (b)")
    ap.add_argument("--sample-resolution", type=int, default=EvalConfig.sample_resolution)
    ap.add_argument("--pca-components", type=int, default=EvalConfig.pca_components,
                    help="z_cut directions of (c); 0 skips (c)")
    ap.add_argument("--out", type=Path, default=None, help="folder of eval.json "
                    "(default runs/eval_<cluster>)")
    ap.add_argument("--prototypes-png", type=Path, default=None,
                    help="also render every prototype of every available cluster here")
    ap.add_argument("--threads", type=int, default=None, help="torch threads")
    ap.add_argument("--probe-fraction", type=float, default=None,
                    help="share of UDF samples around other garments of the cluster "
                    "(default: as the weights were trained)")
    ap.add_argument("--fixed-samples", action="store_true",
                    help="fit z to the fixed UDF samples only (no SurfaceQuery)")
    ap.add_argument("--no-project", action="store_true",
                    help="keep the marching-cubes shell (SMPLicit(project_meshes=False))")
    return ap


def _evaluate_clusters(ap: argparse.ArgumentParser, args: argparse.Namespace,
                       model: SMPLicit) -> None:
    """Evaluate the clusters of ``--cluster``, write ``eval.json`` after each, print the table."""
    clusters = (model.available() if args.cluster == "all"
                else [c.strip() for c in args.cluster.split(",") if c.strip()])
    for c in clusters:
        if c not in CLUSTERS:
            ap.error(f"unknown cluster {c!r}; expected one of {', '.join(CLUSTERS)}")
    if args.weights is not None and len(clusters) != 1:
        ap.error("--weights names one file: give a single --cluster")
    if not clusters:
        ap.error(f"no weights in {model.weights_dir}")
    out = args.out or Path("runs") / f"eval_{'_'.join(clusters)}"
    results = []
    for c in clusters:
        cfg = EvalConfig(cluster=c, n_garments=args.n, seed=args.seed,
                         fit_steps=args.fit_steps, resolutions=args.resolutions,
                         n_samples=args.samples, sample_resolution=args.sample_resolution,
                         pca_components=args.pca_components,
                         probe_fraction=args.probe_fraction,
                         query_surface=not args.fixed_samples)
        try:
            results.append(evaluate_cluster(cfg, args.weights, model))
        except FileNotFoundError as exc:
            ap.error(str(exc))
        write_json(out / "eval.json", {"clusters": results})
    print(format_table(results))
    print(f"wrote {out / 'eval.json'}")


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.cluster is None and args.prototypes_png is None:
        ap.error("give --cluster and/or --prototypes-png")
    if args.seed < MIN_HELD_OUT_SEED:
        ap.error(f"--seed must be >= {MIN_HELD_OUT_SEED} (held-out garments)")
    model = SMPLicit(weights_dir=args.weights_dir, project_meshes=not args.no_project)
    if args.cluster is not None:
        _evaluate_clusters(ap, args, model)
    if args.prototypes_png is not None:
        labels = render_prototypes(model, args.prototypes_png)
        print(f"wrote {args.prototypes_png} ({len(labels)} prototypes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
