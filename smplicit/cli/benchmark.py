"""``python -m smplicit.cli.benchmark``: the held-out benchmark (``docs/benchmark.md``).

    python -m smplicit.cli.benchmark --suite smoke|standard|full --out DIR [--compare OLD.json]
        [--keep-going] [--threads N] [--set STAGE.KEY=VALUE] [--conditions A,B] [--max-images N]

Each condition is generated, run and scored by ``smplicit.benchmark.conditions``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from pathlib import Path

from smplicit.benchmark.conditions import RESULTS_FORMAT, check_bars, run_condition
from smplicit.benchmark.report import compare, load_results, markdown
from smplicit.benchmark.run import machine_info
from smplicit.benchmark.suites import RESERVED_SEED_START, SUITES
from smplicit.benchmark.views import MIN_PIXELS
from smplicit.evaluation.scenes import MISSING_PENALTY_MM

log = logging.getLogger("smplicit.benchmark")


def _parse(argv):
    ap = argparse.ArgumentParser(prog="python -m smplicit.cli.benchmark",
                                 description="Held-out benchmark on reserved seeds.")
    ap.add_argument("--suite", choices=sorted(SUITES), required=True)
    ap.add_argument("--out", type=Path, required=True, help="folder for scenes, runs, results")
    ap.add_argument("--compare", type=Path, metavar="OLD.json",
                    help="an earlier results.json: print and tabulate the deltas")
    ap.add_argument("--keep-going", action="store_true",
                    help="go on with the other conditions after one fails")
    ap.add_argument("--threads", type=int, default=0,
                    help="torch threads per pipeline process (0: the libraries' default, every "
                         "core; 1 keeps times comparable when other jobs share the cores)")
    ap.add_argument("--set", action="append", default=[], metavar="STAGE.KEY=VALUE",
                    help="a pipeline override on top of the suite's (repeatable), e.g. "
                         "fit_garments.fit.start=search to score the brute-force search")
    ap.add_argument("--conditions", help="comma-separated subset (a partial run, for timing)")
    ap.add_argument("--max-images", type=int,
                    help="at most this many images per condition (a partial run, for timing)")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    from smplicit.body import build_body_model
    from smplicit.formats.fileio import atomic_write_bytes

    args = _parse(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    suite = SUITES[args.suite]
    if args.set:
        suite = dataclasses.replace(suite, overrides=(*suite.overrides, *args.set))
    specs = list(suite.conditions)
    if args.conditions:
        specs = [suite.condition(c.strip()) for c in args.conditions.split(",")]
    old = load_results(args.compare) if args.compare else None
    partial = [x for x in (f"conditions {args.conditions}" if args.conditions else None,
                           f"at most {args.max_images} images" if args.max_images else None) if x]
    t0 = time.perf_counter()
    body = build_body_model()
    results = {"format": RESULTS_FORMAT, "suite": suite.name, "budget_minutes": suite.minutes,
               "reserved_seed_start": RESERVED_SEED_START, "overrides": list(suite.overrides),
               "heldout_angles": list(suite.heldout_angles), "samples": suite.samples,
               "missing_penalty_mm": MISSING_PENALTY_MM, "min_view_pixels": MIN_PIXELS,
               "machine": machine_info(args.threads), "partial": ", ".join(partial) or None,
               "conditions": {}}
    for spec in specs:
        entry = run_condition(suite, spec, args.out / spec.name, body, args.threads,
                              args.max_images)
        results["conditions"][spec.name] = entry
        if entry["error"] and not args.keep_going:
            log.error("stopping after %s (use --keep-going to go on)", spec.name)
            break
    precision = next((e["precision"] for e in results["conditions"].values()
                      if e.get("precision")), None)
    results["machine"]["precision"] = precision.get("chosen") if precision else None
    results["machine"]["precision_probe"] = precision
    results["bars"] = check_bars(suite, results["conditions"])
    results["wall_seconds"] = time.perf_counter() - t0
    deltas = compare(results, old) if old is not None else None
    label = None
    if old is not None:
        label = str(args.compare)
        if old.get("suite") != suite.name:  # other scenes: the deltas are not like for like
            label += f", suite {old.get('suite')!r}, other scenes"
            log.warning("comparing suite %s with results of suite %s", suite.name,
                        old.get("suite"))
    text = markdown(results, deltas, label)
    atomic_write_bytes(args.out / "results.json",
                       (json.dumps(results, indent=1, allow_nan=False) + "\n").encode())
    atomic_write_bytes(args.out / "results.md", text.encode())
    print(text)
    failed = [c for c, e in results["conditions"].items() if e["error"]]
    failed_bars = [b for b in results["bars"] if not b["passed"]]
    if failed or failed_bars:
        print(f"FAILED: conditions {failed}, bars "
              f"{[(b['condition'], b['bar']) for b in failed_bars]}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
