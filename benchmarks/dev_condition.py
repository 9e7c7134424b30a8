"""One condition of the held-out benchmark, on development seeds: for tuning, never reporting.

    python benchmarks/dev_condition.py OUT [--condition asreal] [--start 600] [--images 4]
        [--layout native] [--time-native] [--set STAGE.KEY=VALUE ...]

Builds the condition's scenes exactly as the benchmark does (layout, corruption, repeats,
instance-map variants, small photos), but from seeds ``start`` .. ``start + 99``, which must
lie below 1000 (development seeds), runs the pipeline with the standard suite's overrides
plus ``--set``, scores it as the benchmark does, and prints the metrics and what was missed.
``--layout native`` gives the pipeline the same scenes with native body estimates instead of
the condition's FrankMocap files, instance maps as drawn and PNG images (the native folder is
the scenes' own): the as-real condition's time against the native layout, which
``--time-native`` measures in the same command (as the benchmark's as-real condition does).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import smplicit.benchmark.data as benchmark_data
from smplicit.benchmark import conditions
from smplicit.benchmark.suites import SUITES
from smplicit.body import build_body_model

DEV_SEED_END = 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--condition", default="asreal")
    ap.add_argument("--start", type=int, default=600)
    ap.add_argument("--images", type=int, default=4)
    ap.add_argument("--set", action="append", default=[], metavar="STAGE.KEY=VALUE")
    ap.add_argument("--time-native", action="store_true",
                    help="also run the scenes in the native layout, for the time against it")
    ap.add_argument("--layout", choices=("native", "frankmocap"), default=None,
                    help="the body inputs' layout (default: the condition's)")
    args = ap.parse_args()
    if not 0 <= args.start <= DEV_SEED_END - 100:
        ap.error(f"--start must leave its 100 seeds below {DEV_SEED_END} (development seeds)")
    # The condition's own generation, pointed at development seeds.
    benchmark_data.seed_block = lambda suite, name: range(args.start, args.start + 100)
    suite = SUITES["standard"]
    suite = replace(suite, overrides=(*suite.overrides, *args.set))
    spec = replace(suite.condition(args.condition), images=args.images,
                   time_native=args.time_native)
    if args.layout == "native":
        spec = conditions.native_twin(spec)
    elif args.layout:
        spec = replace(spec, layout=args.layout)
    entry = conditions.run_condition(suite, spec, args.out, build_body_model(), threads=0)
    metrics = {k: round(v, 4) for k, v in entry.get("metrics", {}).items()
               if isinstance(v, float)}
    print(json.dumps(metrics, indent=0))
    print("missing:", [(m["item"], m["person"], m["garment"]) for m in entry.get("missing", [])])
    print("instance maps:", entry.get("instance_maps"))
    print("error:", entry.get("error"), "seconds:", round(entry["seconds"]))
    (args.out / "entry.json").write_text(json.dumps(entry, default=str, indent=1))


if __name__ == "__main__":
    main()
