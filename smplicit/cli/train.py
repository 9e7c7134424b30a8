"""``python -m smplicit.cli.train``: train one SMPLicit garment cluster.

    python -m smplicit.cli.train --cluster upper --out runs/upper [--steps 1500] [--resume]
    python -m smplicit.cli.train --cluster upper --out runs/upper_body --body-fraction 0.25
    python -m smplicit.cli.train --cluster upper --garments-folder my_garments/ --out runs/mine
    python -m smplicit.cli.train --cluster upper --out runs/upper --export smplicit/weights/upper.pt

The model, the loss and what is saved are in ``smplicit.training.cluster``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

import torch

from smplicit.body import build_body_model
from smplicit.core.clusters import get_spec
from smplicit.training.cluster import (
    TrainConfig,
    export_weights,
    latent_summary,
    prototype_codes,
    train,
)
from smplicit.training.data import GarmentSamples, SamplingConfig, make_training_set


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Train one SMPLicit garment cluster.")
    ap.add_argument("--cluster", required=True, choices=["upper", "pants", "skirt", "hair", "shoes"])
    ap.add_argument("--out", type=Path, required=True, help="run folder (data cache, checkpoints)")
    ap.add_argument("--steps", type=int, default=TrainConfig.steps)
    ap.add_argument("--n-garments", type=int, default=TrainConfig.n_garments)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--body-fraction", type=float, default=TrainConfig.body_fraction,
                    help="share of UDF samples around the body surface (0.25 recommended)")
    ap.add_argument("--probe-fraction", type=float, default=TrainConfig.probe_fraction,
                    help="share of UDF samples around the other garments of the same body")
    ap.add_argument("--opening-fraction", type=float, default=TrainConfig.opening_fraction,
                    help="share of an open jacket's UDF samples in its opening")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--garments-folder", type=Path, default=None,
                    help="train on your own garments (see train_data.load_garment_folder)")
    ap.add_argument("--export", type=Path, default=None, help="write shipped weights here")
    args = ap.parse_args(argv)
    torch.manual_seed(args.seed)
    cfg = TrainConfig(cluster=args.cluster, steps=args.steps, n_garments=args.n_garments,
                      seed=args.seed, body_fraction=args.body_fraction,
                      probe_fraction=args.probe_fraction,
                      opening_fraction=args.opening_fraction)
    body = build_body_model()
    spec = get_spec(cfg.cluster)
    sampling = SamplingConfig(body_fraction=cfg.body_fraction, probe_fraction=cfg.probe_fraction,
                              opening_fraction=cfg.opening_fraction)
    # The cache name holds every data parameter that varies (the legacy name for the default).
    body_tag = f"_body{cfg.body_fraction:g}" if cfg.body_fraction else ""
    body_tag += f"_probe{cfg.probe_fraction:g}" if cfg.probe_fraction else ""
    body_tag += f"_open{cfg.opening_fraction:g}" if cfg.opening_fraction else ""
    data_path = args.out / f"train_data_{cfg.cluster}_{cfg.n_garments}_{cfg.seed}{body_tag}.npz"
    t0 = time.perf_counter()
    if args.garments_folder is not None:
        from smplicit.training.data import load_garment_folder, samples_from_meshes

        data = samples_from_meshes(body, spec, load_garment_folder(args.garments_folder), cfg.seed,
                                   sampling)
    elif data_path.exists():
        data = GarmentSamples.load(data_path)
    else:
        data = make_training_set(body, spec, cfg.n_garments, cfg.seed, sampling)
        data.save(data_path)
    t_data = time.perf_counter() - t0
    print(f"{cfg.cluster}: {len(data)} garments ready in {t_data:.0f} s", flush=True)
    t1 = time.perf_counter()
    result = train(cfg, data, args.out, resume=args.resume)
    t_train = time.perf_counter() - t1
    latents = latent_summary(result["model"], data, result["codes"])
    protos = prototype_codes(result["model"], cfg.cluster, sampling=sampling)
    summary = {"cluster": cfg.cluster, "data_seconds": t_data, "train_seconds": t_train,
               "final": result["history"][-1] if result["history"] else None,
               "config": asdict(cfg)}
    from smplicit.formats.fileio import atomic_write_bytes

    atomic_write_bytes(args.out / "train_summary.json", json.dumps(summary, indent=1).encode())
    print(json.dumps(summary["final"]), f"train {t_train:.0f} s", flush=True)
    if args.export is not None:
        export_weights(result["model"], latents, protos, result["history"], cfg, args.export)
        print(f"exported {args.export}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
