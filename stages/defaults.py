"""configs/default.yaml, written from the stage config dataclasses::

    python -m stages.defaults --write    # after a config field or its docstring changed
    python -m stages.defaults --check    # exit status 1 when the file is out of date
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from pipeline.defaults import check_file, defaults_yaml, write_file
from stages.graph import build_graph

__all__ = ["DEFAULT_YAML", "REGENERATE", "default_yaml_text", "main"]

DEFAULT_YAML_NAME = "configs/default.yaml"
DEFAULT_YAML = Path(__file__).resolve().parent.parent / DEFAULT_YAML_NAME
REGENERATE = "python -m stages.defaults --write"
"""The command that rewrites ``DEFAULT_YAML``."""

HEADER = f"""\
Every parameter of the pipeline with its default value, written from the config dataclasses
in stages/*.py (the source of truth; the comments are their fields' docstrings, cut to one
line). Do not edit: after changing a field, run  {REGENERATE}
Use:  python run_pipeline.py --images DIR --out DIR --config my.yaml  [stage.key=value ...]
A YAML file only needs the keys it changes. body.* and garments.* on the command line
apply to every stage that has them (weights_dir=DIR is short for garments.weights_dir=DIR).
"""


def default_yaml_text() -> str:
    """What ``DEFAULT_YAML`` should hold for the dataclasses as they are."""
    return defaults_yaml(build_graph(), HEADER)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--write", action="store_true", help=f"rewrite {DEFAULT_YAML_NAME}")
    action.add_argument("--check", action="store_true",
                        help="exit 1 when the file differs from what --write would write")
    args = parser.parse_args(argv)
    text = default_yaml_text()
    if args.write:
        write_file(DEFAULT_YAML, text)
        print(f"wrote {DEFAULT_YAML_NAME}")
        return 0
    if check_file(DEFAULT_YAML, text):
        return 0
    print(f"{DEFAULT_YAML_NAME} is out of date: run  {REGENERATE}", file=sys.stderr)
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
