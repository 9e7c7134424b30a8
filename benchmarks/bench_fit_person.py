"""Seconds for ``fitting.fit_person`` on one upper garment, with and without its offset.

    python benchmarks/bench_fit_person.py [--repeats 3] [--threads 2]

The garment is the tests' T-shirt on the default Anny body, seen at 160 x 160 (the fitting
test's case): the start search, the race and 50 Adam iterations of the default ``FitConfig``,
once with the upper garment's default offset (``per_class.upper.offset_max``: a second fit of
the race's winner with it) and once without. Figures are the best of --repeats.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from timing import best_time  # benchmarks/timing.py (the script's folder is on sys.path)

from smplicit.body import build_body_model
from smplicit.fitting import FitConfig, fit_person
from smplicit.model import SMPLicit


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    import test_fitting as cases

    body = build_body_model()
    model = SMPLicit(body)
    shape, _, camera, _, visible, depth, posed, target = cases._upper_case(
        model, body, model.prototype("t-shirt"))
    for name, cfg in (("with the upper offset (default)", FitConfig()),
                      ("without offsets", FitConfig(per_class={}))):
        _, seconds = best_time(lambda cfg=cfg: fit_person(model, shape, posed, [target], camera,
                                                          depth, visible, cfg), args.repeats)
        print(f"fit_person, one upper garment, {name}: {seconds:.2f} s")


if __name__ == "__main__":
    main()
