#!/usr/bin/env python3
"""Reconstruct clothed people from folders of images: python run_pipeline.py --images DIR --out DIR

Inputs are found beside the images folder (native layout: body_estimates/, cloth_segmentation/,
instance_segmentation/; original SMPLicit layout: smpl_prediction/, cloth_segmentation/,
instance_segmentation/) or given explicitly. Parameters come from the stage dataclasses, then
``--config FILE`` (YAML, one section per stage, see configs/default.yaml), then
``STAGE.KEY=VALUE`` overrides (``fit_garments.fit.iterations=50``). ``body.KEY=VALUE`` and
``garments.KEY=VALUE`` apply to every stage that has them (``body.model=smpl
body.smpl_path=F``; ``garments.model=official garments.weights_dir=CKPT`` for the official
checkpoints); ``weights_dir=DIR`` is short for ``garments.weights_dir=DIR``.

Outputs: OUT/<image>/<stage>/<artifact> (see docs/pipeline.md), OUT/report.html (and its
pages in OUT/report/), OUT/summary.json, OUT/results.csv, OUT/index/ (finished images),
OUT/logs/. A run with ``--shard I/N`` writes no run-level report (the shards would race on
it): once every shard is done, ``--report-only`` writes it for the whole dataset. Exit status
0 when every image completed, 1 when any failed, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

from pipeline import Runner
from pipeline.cli import add_run_options, options_from_args
from pipeline.config import ConfigError, load_configs
from pipeline.runner import LOGGED_PACKAGES

_TABLE_MAX_ITEMS = 50  # larger runs print counts; the report and results.csv have the rest
SHARED = ("body", "garments", "ownership")
"""Config sections several stages have: ``body.X=V`` / ``garments.X=V`` / ``ownership.X=V``
set all of them."""


def expand_shared_overrides(graph, overrides: list[str]) -> list[str]:
    """``body.X=V`` / ``garments.X=V`` -> the same override for every stage that has it;
    ``weights_dir=V`` is short for ``garments.weights_dir=V``."""
    out = []
    for item in overrides:
        if item.startswith("weights_dir="):
            item = "garments." + item
        key = item.split("=", 1)[0]
        head = key.split(".", 1)[0]
        if head in SHARED and head not in graph.names:
            for stage in graph.stages:
                fields = {f.name for f in dataclasses.fields(stage.config_cls)}
                if head in fields:
                    out.append(f"{stage.name}.{item}")
        else:
            out.append(item)
    return out


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=Path, required=True, help="folder of images (or its parent)")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--config", type=Path, help="YAML file, one section per stage")
    ap.add_argument("overrides", nargs="*", metavar="STAGE.KEY=VALUE")
    ap.add_argument("--body-estimates", type=Path, help="folder of body estimates")
    ap.add_argument("--cloth-segmentation", type=Path, help="folder of label maps")
    ap.add_argument("--instance-segmentation", type=Path, help="folder of instance maps")
    add_run_options(ap)
    ap.add_argument("--report-only", action="store_true",
                    help="run no stage: write the report and results table from OUT")
    return ap.parse_intermixed_args(argv)


def main(argv: list[str] | None = None) -> int:
    from smplicit.core.precision import probe_precision
    from stages.discover import DiscoveryError, discover
    from stages.graph import build_graph, check_configs
    from stages.report import write_report

    args = parse_args(argv)
    console = logging.StreamHandler()
    console.setLevel(logging.WARNING)
    console.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    logging.getLogger().addHandler(console)
    graph = build_graph()
    try:
        found = discover(args.images, body_estimates=args.body_estimates,
                         cloth_segmentation=args.cloth_segmentation,
                         instance_segmentation=args.instance_segmentation)
        configs = load_configs(graph, args.config, expand_shared_overrides(graph, args.overrides))
        check_configs(configs)
    except (DiscoveryError, ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for name, reason in found.skipped:
        print(f"skipped {name}: {reason}", file=sys.stderr)
    precision = probe_precision()  # once here; stages and workers read the per-machine cache
    try:
        runner = Runner(graph, args.out, found.items, configs, options_from_args(args),
                        facts={"precision": precision.describe()},
                        log_packages=(*LOGGED_PACKAGES, "smplicit"))  # Anny, Mitsuba
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    names = [i.name for i in found.items]
    machine = {"precision": precision.to_dict()}
    if args.report_only:
        report, summary_json = write_report(args.out, None, names, skipped=found.skipped,
                                            machine=machine)
        print(f"report: {report}\nsummary: {summary_json}")
        return 0
    summary = runner.run()
    if len(runner.items) <= _TABLE_MAX_ITEMS:
        print(summary.table())
    else:
        print(f"{len(runner.items)} images: {summary.counts()}")
    for result in summary.results:
        if result.message:
            print(f"{result.item}/{result.stage}: {result.status}: {result.message}")
    if args.shard is None:
        report, summary_json = write_report(args.out, summary, names, skipped=found.skipped,
                                            machine=machine)
        print(f"report: {report}\nsummary: {summary_json}")
    else:
        print(f"shard {args.shard[0]}/{args.shard[1]} done; once every shard is, write the "
              f"report with: python run_pipeline.py --images {args.images} --out {args.out} "
              "--report-only")
    print(f"log: {summary.log_file}")
    return summary.exit_code


if __name__ == "__main__":
    raise SystemExit(main())
