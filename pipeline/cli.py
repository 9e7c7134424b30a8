"""Command-line front end shared by pipelines: argparse options -> configs, options, a run.

A pipeline's script only supplies its graph and its item discovery::

    def main(argv=None) -> int:
        return run_cli(build_graph(), discover_items, argv)

    python -m smplicit_pipeline INPUT_DIR --out OUT --config my.yaml fit.iterations=50 \\
        [--stage S | --from S --until S] [--force] [--only a,b] [--debug] [--workers N]

Exit status: 0 when every item completed, 1 when any item failed, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from .config import ConfigError, load_configs
from .graph import Graph, GraphError
from .index import parse_shard
from .item_job import Item
from .runner import Runner, RunOptions

__all__ = ["add_run_arguments", "add_run_options", "options_from_args", "run_cli"]


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the runner's arguments (input, --out, --config, overrides, selection...)."""
    parser.add_argument("input", type=Path, help="folder that item discovery reads")
    parser.add_argument("overrides", nargs="*", metavar="STAGE.KEY=VALUE",
                        help="config overrides, e.g. fit.iterations=50")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--config", type=Path, help="YAML file, one section per stage")
    add_run_options(parser)


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """Add the options that become ``RunOptions``: selection, force, debug, parallelism."""
    parser.add_argument("--stage", help="run only this stage (upstream must be cached)")
    parser.add_argument("--from", dest="from_stage", help="run this stage and downstream")
    parser.add_argument("--until", help="run this stage and upstream")
    parser.add_argument("--force", action="store_true", help="rerun selected stages")
    parser.add_argument("--only", action="append", metavar="ITEM[,ITEM]",
                        help="run only these items (repeatable, comma-separated)")
    parser.add_argument("--debug", action="store_true", help="write debug outputs")
    parser.add_argument("--workers", type=int, default=1, help="parallel items (processes)")
    parser.add_argument("--executor", default="local", choices=("local", "ray"))
    parser.add_argument("--ray-address", help="Ray cluster to join (default: a local Ray)")
    parser.add_argument("--cpus-per-image", type=float, default=1.0,
                        help="CPUs (and threads) of each image's Ray task")
    parser.add_argument("--shard", type=_shard_arg, metavar="I/N",
                        help="run only shard I of N (0 <= I < N), split by a hash of the "
                             "item name: one per Slurm array task")
    parser.add_argument("--no-progress", action="store_true", help="no progress output")


def _shard_arg(text: str) -> tuple[int, int]:
    try:
        return parse_shard(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def options_from_args(args: argparse.Namespace) -> RunOptions:
    only = None
    if args.only:
        only = tuple(name for group in args.only for name in group.split(",") if name)
    return RunOptions(stage=args.stage, from_stage=args.from_stage, until=args.until,
                      force=args.force, only=only, debug=args.debug, workers=args.workers,
                      executor=args.executor, ray_address=args.ray_address,
                      cpus_per_image=args.cpus_per_image, shard=args.shard,
                      progress=False if args.no_progress else None)


def run_cli(graph: Graph, discover: Callable[[Path], Sequence[Item]],
            argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Parse ``argv``, run ``graph`` over ``discover(input)``; return the exit status."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    add_run_arguments(parser)
    args = parser.parse_intermixed_args(argv)  # overrides may follow options
    # The console gets warnings and errors only; the run log (OUT/logs) gets everything.
    console = logging.StreamHandler()
    console.setLevel(logging.WARNING)
    console.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    logging.getLogger().addHandler(console)
    try:
        try:
            configs = load_configs(graph, args.config, args.overrides)
            runner = Runner(graph, args.out, discover(args.input), configs,
                            options_from_args(args))
        except (ConfigError, GraphError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        summary = runner.run()
    finally:
        logging.getLogger().removeHandler(console)
    print(summary.table())
    for result in summary.results:
        if result.message:
            print(f"{result.item}/{result.stage}: {result.status}: {result.message}")
    print(f"log: {summary.log_file}")
    return summary.exit_code
