"""How good a start the start regressor gives, against the mean code and the search.

On fresh random views (bodies, poses and cameras the regressor never saw, ``--seed``) and
codes drawn from the latent statistics, each candidate start is scored by the IoU of its
garment's coverage of the probe rays with the true code's coverage (the silhouette the fit
is after, at the probe pixels):
- ``mean``: the latent mean;
- ``regressed``: the regressor's code, from the true probes (and with a disc of them unknown);
- ``search-N``: the best of N codes drawn as the fit's search draws them, picked with the
  truth (an upper bound on what ranking them by the fit's loss can pick);
- ``best start``: the best of the regressed code, the mean and the prototypes, picked with the
  truth (what the fit's ranking of those starts can reach).

    python benchmarks/bench_start_regressor.py --cluster upper [--views 20 --codes 8]
        [--regressor smplicit/weights/start_upper.pt]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU along the last axis of bool arrays (1 where both are empty)."""
    inter = (a & b).sum(-1)
    union = (a | b).sum(-1)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def main() -> None:
    from smplicit.body import build_body_model
    from smplicit.core.model import SMPLicit
    from smplicit.core.start_regressor import (
        LATTICE,
        ClusterStart,
        load_start_regressor,
        read_network,
    )
    from smplicit.training.starts import (
        StartTrainConfig,
        _occlude,
        coverage,
        probe_values,
        random_view,
    )

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cluster", default="upper")
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--codes", type=int, default=8)
    ap.add_argument("--search", type=int, default=128)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--regressor", default="", help="a start_<cluster>.pt (default: shipped)")
    args = ap.parse_args()
    torch.set_num_threads(2)
    model = SMPLicit(build_body_model())
    weights = model.cluster(args.cluster)
    if args.regressor:
        start = ClusterStart(args.cluster, read_network(args.regressor), weights.latents)
    else:
        start = load_start_regressor(weights)
    if start is None:
        raise SystemExit(f"no start regressor for {args.cluster}")
    rng = np.random.default_rng(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    protos = [model.mean_code(args.cluster)] + [model.prototype(n) for n in weights.prototypes]
    occ_cfg = StartTrainConfig(cluster=args.cluster, occlusion=1.0)
    rows: dict[str, list[float]] = {k: [] for k in
                                    ("mean", "regressed", "regressed, occluded",
                                     f"search-{args.search}", "best start")}
    t0 = time.perf_counter()
    for _ in range(args.views):
        view = random_view(model, args.cluster, rng)
        truth = [model.sample(args.cluster, generator=gen) for _ in range(args.codes)]
        draws = [model.sample(args.cluster, generator=gen) for _ in range(args.search)]
        cov_t = coverage(model, args.cluster, view, truth)
        cov_d = coverage(model, args.cluster, view, draws)
        cov_p = coverage(model, args.cluster, view, protos)
        probes = torch.from_numpy(probe_values(view, cov_t))
        axis = torch.from_numpy(view.axis)[None].expand(len(truth), -1)
        occluded = _occlude(probes, LATTICE[args.cluster], occ_cfg,
                            torch.Generator().manual_seed(1))
        preds = []
        for p in (probes, occluded):
            with torch.no_grad():
                z = start.mean + start.std * start.net(p, axis)
            preds.append([start.code_from(z[i]) for i in range(len(truth))])
        cov_r = coverage(model, args.cluster, view, preds[0])
        cov_o = coverage(model, args.cluster, view, preds[1])
        for i in range(len(truth)):
            t = cov_t[i]
            rows["mean"].append(float(_iou(cov_p[0], t)))
            rows["regressed"].append(float(_iou(cov_r[i], t)))
            rows["regressed, occluded"].append(float(_iou(cov_o[i], t)))
            rows[f"search-{args.search}"].append(float(_iou(cov_d, t[None]).max()))
            rows["best start"].append(float(max(_iou(cov_p, t[None]).max(),
                                                _iou(cov_r[i], t))))
    print(f"{args.cluster}: {args.views} views x {args.codes} codes, "
          f"{time.perf_counter() - t0:.0f} s")
    print(f"{'start':<22} {'IoU mean':>9} {'median':>7} {'10th pct':>9}")
    for name, v in rows.items():
        v = np.asarray(v)
        print(f"{name:<22} {v.mean():9.3f} {np.median(v):7.3f} {np.percentile(v, 10):9.3f}")


if __name__ == "__main__":
    main()
