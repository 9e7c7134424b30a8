"""Seconds to fit all garments of one person, per precision, side by side.

    python benchmarks/bench_fit_person.py --run out/demo [--only IMAGE ...] [--threads 2]
        [--configs auto float32 bfloat16 baseline search regress]
    python benchmarks/bench_fit_person.py              # the tests' T-shirt case alone

With ``--run``: the ``fit_garments`` stage is rerun in memory on every image of a finished
pipeline run (its refined bodies, garment masks and person masks), once per config:
``auto`` (the defaults: the precision this machine's probe chose), ``float32`` and
``bfloat16`` (the defaults with that precision forced for the search and the nearest-point
pass); ``search``: the defaults with the brute-force search instead of the start regressor
(``fit.start: search``, with ``screen_keep: 16, race_starts: 4, nearest_window: 3`` as it
was tuned); ``regress``: the defaults with ``fit.start: regress``; and ``baseline``: float32
with the brute-force search (every code ranked on the search's rays, no first screening,
4 starts raced), a full nearest-point pass every step and every iteration run (no early
stop). A name may carry ``:key=value,...``, ``FitConfig`` fields set on top. Per person it
prints the seconds of each, and at the end the median and slowest person of each. Runs
alternate per image, so a drift in the machine's speed hits every config alike. Where
bfloat16 is emulated (10-50x slower), time it on one image: ``--only demo_0100 --configs
bfloat16 float32``.

Without ``--run``: one upper garment (the fitting tests' T-shirt at 160 x 160), best of
``--repeats``.

The first lines say which CPU this is, the torch kernel level, the capping variables in force
(an AVX2 stand-in sets them) and what ``auto`` resolved to.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import re
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from timing import best_time  # benchmarks/timing.py (the script's folder is on sys.path)

from smplicit.core.precision import probe_precision

CONFIGS = ("auto", "float32", "bfloat16", "baseline", "search", "regress")
_PERSON_LINE = re.compile(r"person (\d+): (\d+) garments fitted in ([\d.]+) s")


class _PersonTimes(logging.Handler):
    """Collects the stage's "person N: K garments fitted in X s" lines."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.times: list[tuple[int, int, float]] = []

    def emit(self, record: logging.LogRecord) -> None:
        m = _PERSON_LINE.search(record.getMessage())
        if m:
            self.times.append((int(m[1]), int(m[2]), float(m[3])))


def _stage_inputs(run: Path, image: str) -> dict:
    from pipeline.artifacts import read_artifact

    base = run / image
    return {"bodies": read_artifact(base / "body_refinement" / "bodies.json", "json"),
            "garment_masks": read_artifact(base / "cloth_segmentation" / "garment_masks.npz",
                                           "npz"),
            "person_masks": read_artifact(base / "person_masks" / "person_masks.npz", "npz")}


def _config(name: str):
    from stages.fit_garments import FitGarmentsConfig

    cfg = FitGarmentsConfig()
    return dataclasses.replace(cfg, fit=_fit_config(cfg.fit, name))


def _fit_config(fit, name: str):
    """The default ``FitConfig`` ``fit`` as the bench's config ``name`` changes it; a name may
    end in ``:key=value,...``, fields of ``FitConfig`` set on top (``regress:race_starts=2``)."""
    if ":" in name:
        import yaml

        name, extra = name.split(":", 1)
        fields = {k: yaml.safe_load(v) for k, v in (kv.split("=", 1) for kv in extra.split(","))}
        return dataclasses.replace(_fit_config(fit, name), **fields)
    if name == "auto":
        return fit
    if name == "regress":
        return dataclasses.replace(fit, start="regress")
    if name == "search":  # the brute-force search as it was tuned
        return dataclasses.replace(fit, start="search", screen_keep=16, race_starts=4,
                                   nearest_window=3)
    if name == "baseline":
        return dataclasses.replace(fit, start="search", race_starts=4, search_dtype="float32",
                                   nearest_dtype="float32", screen_ray_fraction=0.0,
                                   nearest_window=0, race_refresh=1, stop_patience=0)
    return dataclasses.replace(fit, search_dtype=name, nearest_dtype=name)


def bench_run(run: Path, only: list[str] | None, configs: list[str]) -> None:
    from stages import fit_garments

    images = sorted(p.name for p in run.iterdir()
                    if (p / "body_refinement" / "bodies.json").is_file())
    images = [i for i in images if not only or i in only]
    if not images:
        raise SystemExit(f"{run}: no image with body_refinement/bodies.json (run the pipeline "
                         "first)")
    handler = _PersonTimes()
    logging.getLogger("stages.fit_garments").addHandler(handler)
    logging.getLogger("stages.fit_garments").setLevel(logging.INFO)
    rows: dict[tuple[str, int], dict[str, float]] = {}
    garments: dict[tuple[str, int], int] = {}
    for image in images:
        inputs = _stage_inputs(run, image)
        for name in configs:
            handler.times.clear()
            fit_garments.run(inputs, _config(name))
            for pid, n, seconds in handler.times:
                rows.setdefault((image, pid), {})[name] = seconds
                garments[(image, pid)] = n
    print(f"{'image':<14} {'person':>6} {'garments':>8} " + " ".join(f"{n:>9}" for n in
                                                                     configs))
    for (image, pid), t in rows.items():
        print(f"{image:<14} {pid:>6} {garments[(image, pid)]:>8} "
              + " ".join(f"{t.get(n, float('nan')):>8.1f}s" for n in configs))
    for stat, fn in (("median", statistics.median), ("slowest", max), ("total", sum)):
        print(f"{stat + ' person' * (stat != 'total'):<30} " + " ".join(
            f"{fn([t[n] for t in rows.values() if n in t]):>8.1f}s" for n in configs))


def bench_case(repeats: int, configs: list[str]) -> None:
    import test_fitting as cases

    from smplicit.body import build_body_model
    from smplicit.core.model import SMPLicit
    from smplicit.fitting import FitConfig, fit_person

    body = build_body_model()
    model = SMPLicit(body)
    shape, _, camera, _, visible, depth, posed, target = cases._upper_case(
        model, body, model.prototype("t-shirt"))
    for name in configs:
        cfg = _fit_config(FitConfig(), name)
        _, seconds = best_time(lambda cfg=cfg: fit_person(model, shape, posed, [target], camera,
                                                          depth, visible, cfg), repeats)
        print(f"fit_person, one upper garment, {name}: {seconds:.2f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, help="a finished pipeline run (its OUT folder)")
    parser.add_argument("--only", nargs="*", help="images of the run to time")
    parser.add_argument("--configs", nargs="+", default=["auto", "float32", "baseline"],
                        help=f"of {', '.join(CONFIGS)}, each optionally NAME:key=value,...")
    parser.add_argument("--repeats", type=int, default=3, help="without --run: best of")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    unknown = [n for n in args.configs if n.split(":")[0] not in CONFIGS]
    if unknown:
        parser.error(f"--configs: unknown {', '.join(unknown)}; expected {', '.join(CONFIGS)}")
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    probe = probe_precision()
    print(f"{probe.describe()}\ncpu flags: {' '.join(probe.machine['flags'])}; caps: "
          f"{probe.machine['caps'] or 'none'}; threads {args.threads}")
    if args.run:
        bench_run(args.run, args.only, args.configs)
    else:
        bench_case(args.repeats, args.configs)
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
