"""A small, generic DAG runner: declared stages, content-hashed caching, atomic artifacts.

See docs/pipeline.md. The pieces:
- ``graph``: ``Stage`` specs and the validated ``Graph``;
- ``artifacts``: artifact kinds (codecs) and atomic writes;
- ``cache``: cache keys and the per-item manifest;
- ``config``: frozen config dataclasses from defaults + YAML + ``key=value``;
- ``runner`` / ``item_job``: the ``Runner`` and what it does per item;
- ``executors``: serial, process-pool (and Ray) execution of items;
- ``cli``: argparse front end.
"""

from .artifacts import ArtifactError, ArtifactKind, read_artifact, register_kind, write_artifact
from .cache import NOT_SIGNIFICANT, Manifest, significant_config, stage_key
from .cli import run_cli
from .config import (
    ConfigError,
    apply_dict,
    apply_overrides,
    build_config,
    load_configs,
    to_dict,
)
from .graph import Graph, GraphError, Stage
from .item_job import Item
from .results import RunSummary, StageResult, StageStatus
from .runner import Runner, RunOptions

__all__ = [
    "NOT_SIGNIFICANT",
    "ArtifactError",
    "ArtifactKind",
    "ConfigError",
    "Graph",
    "GraphError",
    "Item",
    "Manifest",
    "RunOptions",
    "RunSummary",
    "Runner",
    "Stage",
    "StageResult",
    "StageStatus",
    "apply_dict",
    "apply_overrides",
    "build_config",
    "load_configs",
    "read_artifact",
    "register_kind",
    "run_cli",
    "significant_config",
    "stage_key",
    "to_dict",
    "write_artifact",
]
