"""``python -m smplicit.cli.train_start``: train a cluster's start regressor.

    python -m smplicit.cli.train_start --cluster upper [--bodies 150 --codes 16]
        [--out smplicit/weights/start_upper.pt] [--seed 0]

The examples and the training are in ``smplicit.training.starts``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from smplicit.core.start_regressor import LATTICE, save_start_regressor, start_file
from smplicit.training.starts import StartTrainConfig, make_examples, train_regressor


def main(argv: list[str] | None = None) -> None:
    from smplicit.body import build_body_model
    from smplicit.core.model import SMPLicit

    ap = argparse.ArgumentParser(description="Train a cluster's start regressor.")
    ap.add_argument("--cluster", required=True, choices=sorted(LATTICE))
    ap.add_argument("--bodies", type=int, default=StartTrainConfig.bodies)
    ap.add_argument("--codes", type=int, default=StartTrainConfig.codes)
    ap.add_argument("--steps", type=int, default=StartTrainConfig.steps)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--weights-dir", default="", help="decoder weights (default: shipped)")
    ap.add_argument("--out", default="", help="default: start_<cluster>.pt beside the weights")
    ap.add_argument("--examples", default="",
                    help="npz of examples: read when it exists, else made and written there")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    cfg = StartTrainConfig(cluster=args.cluster, bodies=args.bodies, codes=args.codes,
                           steps=args.steps, seed=args.seed)
    model = SMPLicit(build_body_model(), weights_dir=args.weights_dir or None)
    weights = model.cluster(cfg.cluster)
    t0 = time.perf_counter()
    cached = Path(args.examples) if args.examples else None
    if cached is not None and cached.is_file():
        with np.load(cached) as f:
            data = dict(f)
        bodies = int(data["body"].max()) + 1
        cfg = StartTrainConfig(**{**asdict(cfg), "bodies": bodies,
                                  "codes": len(data["z"]) // bodies, "regressor": cfg.regressor})
    else:
        data = make_examples(model, cfg)
        if cached is not None:
            np.savez_compressed(cached, **data)
    t_data = time.perf_counter() - t0
    net, figures = train_regressor(data, cfg)
    figures.update(data_s=round(t_data, 1), train_s=round(time.perf_counter() - t0 - t_data, 1),
                   coverage=float((data["probes"] > 0).mean()))
    out = Path(args.out) if args.out else start_file(weights.path.parent, cfg.cluster)
    info = {"config": asdict(cfg), "figures": figures}
    save_start_regressor(out, cfg.cluster, net, weights.path, info)
    print(json.dumps({"out": str(out), **figures}, indent=1))


if __name__ == "__main__":
    main()
