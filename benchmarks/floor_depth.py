"""Depth from a shared floor, judged in 3D: would putting every person's feet on one floor
correct their distances? Prints the 3D vertex error to the true bodies before and after.

    python benchmarks/floor_depth.py TRUTH RUN [--depth-std 0.05] [--sole-std 0.03]
        [--bodies refined|estimate] [--depth-noise 0.0]

TRUTH and RUN as for ``benchmarks/body_refinement_3d.py`` (a ``benchmarks/dev_condition.py``
output: ``OUT/data/truth`` and ``OUT/run``). In each image with two people or more, each
person's lowest vertex along the true floor normal (world up, an oracle) is a contact point;
each person moves along the camera ray through their centroid by a fraction ``u_i`` of their
distance, and the floor height ``h`` and the ``u_i`` minimise, by linear least squares,
``sum (u_i / depth_std)^2 + ((1 + u_i) c_i - h)^2 / sole_std^2`` (``c_i`` the contact's height
relative to the camera): the estimate's relative depth error against the contact's height
error. ``--depth-noise`` first moves each person by a random fraction of their distance (std),
as an estimator whose depth comes from a person's size would. Development seeds only.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from smplicit.body import build_body_model
from smplicit.geometry.camera import Camera

UP = np.array([0.0, 1.0, 0.0])  # the synthetic scenes' floor normal


def floor_fractions(contacts: np.ndarray, depth_std: float, sole_std: float) -> np.ndarray:
    """(N,) depth fractions ``u_i`` from contact heights (N,) relative to the camera."""
    n = len(contacts)
    a = np.zeros((2 * n, n + 1))
    b = np.zeros(2 * n)
    a[np.arange(n), np.arange(n)] = 1 / depth_std
    a[n + np.arange(n), np.arange(n)] = contacts / sole_std
    a[n:, n] = -1 / sole_std
    b[n:] = -contacts / sole_std
    return np.linalg.lstsq(a, b, rcond=None)[0][:n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("truth", type=Path)
    ap.add_argument("run", type=Path)
    ap.add_argument("--depth-std", type=float, default=0.05)
    ap.add_argument("--sole-std", type=float, default=0.03)
    ap.add_argument("--bodies", choices=("refined", "estimate"), default="refined")
    ap.add_argument("--depth-noise", type=float, default=0.0)
    args = ap.parse_args()
    body = build_body_model()

    def vertices(p: dict) -> np.ndarray:
        t = [torch.tensor(p[k], dtype=torch.float32)[None] for k in ("shape", "pose", "transl")]
        with torch.no_grad():
            return body(*t).vertices[0].numpy()

    before, after = [], []
    for item in sorted(args.run.iterdir()):
        path = item / "body_refinement" / "bodies.json"
        truth_path = args.truth / "gt" / item.name / "index.json"
        if not path.is_file() or not truth_path.is_file():
            continue
        index = json.loads(truth_path.read_text())
        truth = {int(p["id"]): p for p in index["people"]}
        center = Camera.from_dict(index["camera"]).center
        people = [p for p in json.loads(path.read_text())["people"] if int(p["id"]) in truth]
        if args.bodies == "estimate":
            people = [{**p, **p["estimate"]} for p in people]
        rng = np.random.default_rng(sum(map(ord, item.name)))
        fitted = [v + rng.normal(0, args.depth_noise) * (v.mean(0) - center)
                  for v in map(vertices, people)]
        u = np.zeros(len(people))
        if len(people) >= 2:
            contacts = np.array([float((v[np.argmin(v @ UP)] - center) @ UP) for v in fitted])
            u = floor_fractions(contacts, args.depth_std, args.sole_std)
        for p, v, ui in zip(people, fitted, u, strict=True):
            true = vertices(truth[int(p["id"])])
            before.append(np.linalg.norm(v - true, axis=1).mean() * 1000)
            after.append(np.linalg.norm(v + ui * (v.mean(0) - center) - true, axis=1).mean()
                         * 1000)
        print(f"{item.name}: {len(people)} people, depth fractions {np.round(u, 4).tolist()}")
    if not before:
        raise SystemExit(f"no person of {args.run} has ground truth in {args.truth}")
    print(f"mean 3D vertex error over {len(before)} people (mm): before {np.mean(before):.1f} "
          f"after {np.mean(after):.1f}")


if __name__ == "__main__":
    main()
