"""Cache keys and the per-item manifest.

A stage's cache key is the sha256 of the sorted-key JSON of::

    {"stage": name, "version": version, "config": <significant config fields>,
     "inputs": {input name: sha256 of that input's content}}

Inputs enter by *content* hash (item files and upstream artifacts alike), not by the
upstream stage's key: a stage whose upstream reran but produced the same bytes stays cached
(early cut-off), and a hand-edited input file is noticed. Config fields that cannot change a
result (``NOT_SIGNIFICANT``: device, verbosity, ...) are left out, as luigi does. An optional
item input that an item lacks enters as ``ABSENT_INPUT`` instead of a hash.

``OUT/<item>/manifest.json`` records, per stage: status, key, output files with their
sha256, and timings or the error. A stage is cached when its record says ``done`` with the
current key and every output file exists with the recorded hash.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .artifacts import ArtifactError, atomic_write_bytes, sha256_bytes, sha256_file
from .config import to_dict
from .graph import Stage

__all__ = [
    "ABSENT_INPUT",
    "NOT_SIGNIFICANT",
    "Manifest",
    "ManifestError",
    "OutputRecord",
    "StageRecord",
    "cache_miss_reason",
    "significant_config",
    "stage_key",
]

# Field names that never enter a cache key, at any nesting depth. A config class can add its
# own with a ``NOT_SIGNIFICANT: ClassVar[frozenset[str]]`` attribute.
NOT_SIGNIFICANT: frozenset[str] = frozenset(
    {"device", "verbose", "verbosity", "log_level", "progress", "num_threads", "num_workers"})

# What an optional item input that an item lacks contributes to a cache key in place of a
# content hash (never a sha256 hex digest, so it cannot collide with a file's hash).
ABSENT_INPUT = "absent"

MANIFEST_NAME = "manifest.json"
_MANIFEST_FORMAT = 1


class ManifestError(RuntimeError):
    """A manifest file exists but cannot be read; the message names it."""


def _insignificant(cfg: Any) -> frozenset[str]:
    return NOT_SIGNIFICANT | frozenset(getattr(type(cfg), "NOT_SIGNIFICANT", ()))


def _with_content(cfg: Any, out: dict[str, Any]) -> dict[str, Any]:
    content = getattr(cfg, "cache_content", None)
    return {**out, "_content": content()} if callable(content) else out


def _significant_value(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        skip = _insignificant(value)
        return _with_content(value, {f.name: _significant_value(getattr(value, f.name))
                                     for f in dataclasses.fields(value) if f.name not in skip})
    return to_dict(value)


def significant_config(stage: Stage, cfg: Any) -> dict[str, Any]:
    """The config fields of ``cfg`` that enter ``stage``'s cache key, as plain data.

    A config (or a config inside it) whose fields name files (a label scheme, garment
    weights) gives what they hold with a ``cache_content()`` method; it enters the key as
    ``_content``, so that replacing such a file in place reruns the stage."""
    if stage.significant is not None:
        return _with_content(cfg, {name: _significant_value(getattr(cfg, name))
                                   for name in stage.significant})
    return _significant_value(cfg)


def stage_key(stage: Stage, cfg: Any, input_hashes: Mapping[str, str]) -> str:
    """Cache key of ``stage`` run with ``cfg`` on inputs with content hashes ``input_hashes``."""
    identity = {
        "stage": stage.name,
        "version": stage.version,
        "config": significant_config(stage, cfg),
        "inputs": {name: input_hashes[name] for name in stage.inputs},
    }
    # default=str: a config value JSON does not know (rare) still hashes deterministically.
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"), default=str)
    return sha256_bytes(text.encode("utf-8"))


@dataclass
class OutputRecord:
    """One written artifact: its path relative to the item folder and its content hash."""

    file: str
    sha256: str


@dataclass
class StageRecord:
    """What the manifest remembers about one stage of one item."""

    status: str  # "done" | "failed" | "skipped"
    key: str | None = None
    version: str | None = None
    outputs: dict[str, OutputRecord] = field(default_factory=dict)
    debug_outputs: dict[str, OutputRecord] = field(default_factory=dict)
    debug: bool = False  # ran with --debug (its debug outputs, if any, were written)
    started_at: str | None = None
    seconds: float | None = None
    error: str | None = None
    traceback: str | None = None

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StageRecord:
        data = dict(data)
        for name in ("outputs", "debug_outputs"):
            data[name] = {k: OutputRecord(**v) for k, v in (data.get(name) or {}).items()}
        return cls(**data)


class Manifest:
    """``OUT/<item>/manifest.json``: one ``StageRecord`` per stage, saved atomically."""

    def __init__(self, path: Path, item: str, stages: dict[str, StageRecord] | None = None):
        self.path = Path(path)
        self.item = item
        self.stages: dict[str, StageRecord] = stages or {}

    @classmethod
    def load(cls, path: Path, item: str) -> Manifest:
        """The manifest at ``path``, or an empty one if there is none yet."""
        path = Path(path)
        if not path.exists():
            return cls(path, item)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            stages = {name: StageRecord.from_dict(rec) for name, rec in data["stages"].items()}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ManifestError(f"cannot read manifest {path} ({type(exc).__name__}: {exc}); "
                                "delete it to recompute this item") from exc
        return cls(path, item, stages)

    def save(self) -> None:
        data = {
            "format": _MANIFEST_FORMAT,
            "item": self.item,
            "stages": {name: dataclasses.asdict(rec) for name, rec in self.stages.items()},
        }
        atomic_write_bytes(self.path, (json.dumps(data, indent=2) + "\n").encode("utf-8"))

    def get(self, stage: str) -> StageRecord | None:
        return self.stages.get(stage)

    def set(self, stage: str, record: StageRecord) -> None:
        self.stages[stage] = record
        self.save()

    def drop(self, stage: str) -> None:
        """Forget a stage (before rerunning it, so a killed run leaves no stale entry)."""
        if self.stages.pop(stage, None) is not None:
            self.save()


def _files_changed(records: Mapping[str, OutputRecord], item_dir: Path) -> str | None:
    for name, rec in records.items():
        path = item_dir / rec.file
        try:
            if sha256_file(path) != rec.sha256:
                return f"output {name!r} ({rec.file}) changed on disk"
        except ArtifactError:
            return f"output {name!r} ({rec.file}) is missing"
    return None


def cache_miss_reason(record: StageRecord | None, key: str, stage: Stage, item_dir: Path,
                      debug: bool) -> str | None:
    """Why the stage must run, or None when its cached outputs are valid for ``key``.

    With ``debug``, a record without its debug outputs counts as a miss, so that ``--debug``
    produces the debug files of stages cached by a plain run.
    """
    if record is None:
        return "not run before"
    if record.status != "done":
        return f"last run {record.status}"
    if record.key != key:
        return "config, version or inputs changed"
    if set(record.outputs) != set(stage.outputs):
        return "declared outputs changed"
    changed = _files_changed(record.outputs, item_dir)
    if changed:
        return changed
    if debug and stage.debug_outputs:
        if not record.debug:
            return "debug outputs not written yet"
        return _files_changed(record.debug_outputs, item_dir)
    return None
