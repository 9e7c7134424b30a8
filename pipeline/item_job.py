"""Running the stages of one item: cache checks, input loading, atomic outputs, the manifest.

``run_item`` is what an executor calls, once per item, possibly in another process; the
``ItemJob`` it gets carries everything it needs (graph, configs, plan), so it must pickle.

Order of writes for a stage that runs, which is what makes a killed run resumable:
1. drop the stage's manifest entry (saved atomically),
2. write each output atomically (``*.tmp-*`` then rename),
3. record the stage as ``done`` with its key and output hashes.
A kill before step 3 leaves no entry, so the next run recomputes the stage; a kill inside
step 2 leaves at worst a ``*.tmp-*`` file, which the next run of the stage deletes.

One process works on an item at a time: ``run_item`` holds an exclusive lock on
``<item>/manifest.json.lock`` (``flock``) while it walks the plan. A worker orphaned by a
killed driver may still be finishing an item when the restarted run reaches it; the new
worker then waits for it instead of racing it on the manifest.
"""

from __future__ import annotations

import contextlib
import logging
import os
import resource
import shutil
import socket
import sys
import time
import traceback
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from tqdm import tqdm

from .artifacts import ArtifactError, get_kind, read_artifact, sha256_file, write_artifact
from .cache import (
    ABSENT_INPUT,
    MANIFEST_NAME,
    Manifest,
    ManifestError,
    OutputRecord,
    StageRecord,
    cache_miss_reason,
    stage_key,
)
from .graph import Graph, Stage
from .results import StageResult, StageStatus

__all__ = ["Item", "ItemJob", "ItemOutcome", "artifact_path", "run_item"]

log = logging.getLogger("pipeline.runner")

DEBUG_DIR = "debug"


@dataclass(frozen=True)
class Item:
    """One unit of work (an image, a person...): a name and its item-input files."""

    name: str
    inputs: dict[str, Path] = field(default_factory=dict)


@dataclass(frozen=True)
class ItemJob:
    """Everything ``run_item`` needs; built by the Runner, shipped to a worker."""

    graph: Graph
    item: Item
    item_dir: Path
    configs: dict[str, Any]
    plan: tuple[str, ...]  # stages to consider, topological order: selected + their upstream
    selected: frozenset[str]  # stages allowed to run; the others must be cached
    force: bool = False
    debug: bool = False
    progress: bool = False


@dataclass(frozen=True)
class ItemOutcome:
    """What ``run_item`` sends back: the stage results and where and how the job ran."""

    results: list[StageResult]
    seconds: float
    node: str
    """``host:pid`` of the process that ran it."""
    peak_rss_mb: float
    """That process's peak resident memory so far, in MiB (``getrusage``)."""
    files: dict[str, list[int]] = field(default_factory=dict)
    """Path relative to the item folder -> [size, mtime_ns] of the manifest and of every
    output it records: what the run index checks before trusting the item as finished."""


def artifact_path(item_dir: Path, stage: str, artifact: str, kind: str,
                  debug: bool = False) -> Path:
    """``<item_dir>/<stage>/[debug/]<artifact>.<ext>``: the folder names say what it holds."""
    folder = item_dir / stage / DEBUG_DIR if debug else item_dir / stage
    return folder / f"{artifact}.{get_kind(kind).ext}"


class _Blocked(Exception):
    """A stage cannot be considered: an input is unavailable (not an error of the stage)."""


@dataclass
class _ItemState:
    """What is known while walking one item's plan."""

    job: ItemJob
    manifest: Manifest
    hashes: dict[str, str] = field(default_factory=dict)  # artifact -> content hash, usable now
    unavailable: dict[str, str] = field(default_factory=dict)  # stage -> why not usable


def run_item(job: ItemJob) -> ItemOutcome:
    """Run (or find cached) every stage of ``job.plan`` for one item, in order, holding the
    item's lock."""
    t0 = time.perf_counter()
    with _item_lock(job.item_dir, job.item.name):
        results, manifest = _run_plan(job)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    peak_mb = peak / 2**20 if sys.platform == "darwin" else peak / 1024  # bytes vs KiB
    return ItemOutcome(results, time.perf_counter() - t0,
                       f"{socket.gethostname()}:{os.getpid()}", round(peak_mb, 1),
                       _file_stats(job.item_dir, manifest))


def _file_stats(item_dir: Path, manifest: Manifest | None) -> dict[str, list[int]]:
    if manifest is None:
        return {}
    names = [MANIFEST_NAME] + [out.file for record in manifest.stages.values()
                               for out in (*record.outputs.values(),
                                           *record.debug_outputs.values())]
    stats = {}
    for name in names:
        path = item_dir / name
        # A bundle is a folder: an in-place edit of a file inside it leaves the folder's own
        # mtime alone, so its files are listed one by one.
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        for file in files:
            try:
                st = file.stat()
            except OSError:
                continue
            stats[file.relative_to(item_dir).as_posix()] = [st.st_size, st.st_mtime_ns]
    return stats


@contextlib.contextmanager
def _item_lock(item_dir: Path, name: str) -> Iterator[None]:
    item_dir.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # not POSIX: one run per OUT at a time, unchecked
        yield
        return
    with open(item_dir / f"{MANIFEST_NAME}.lock", "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.warning("%s: another process holds the item (a run killed earlier?); "
                        "waiting for it", name)
            fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _run_plan(job: ItemJob) -> tuple[list[StageResult], Manifest | None]:
    name = job.item.name
    try:
        manifest = Manifest.load(job.item_dir / MANIFEST_NAME, name)
    except ManifestError as exc:
        log.error("%s: %s", name, exc)
        return [StageResult(name, s, StageStatus.FAILED, 0.0, str(exc)) for s in job.plan], None
    for stray in job.item_dir.glob(f"{MANIFEST_NAME}.tmp-*"):
        stray.unlink(missing_ok=True)  # left by a killed run; never valid
    state = _ItemState(job, manifest)
    results = []
    bar = tqdm(job.plan, desc=name, unit="stage", leave=False, disable=not job.progress)
    for stage_name in bar:
        bar.set_postfix_str(stage_name)
        result = _visit(state, job.graph.stage(stage_name))
        _log_result(result)
        results.append(result)
    bar.close()
    return results, manifest


def _log_result(result: StageResult) -> None:
    where = f"{result.item}/{result.stage}"
    if result.status is StageStatus.FAILED:
        log.error("%s: failed after %.2fs: %s", where, result.seconds, result.message)
    elif result.status in (StageStatus.SKIPPED, StageStatus.MISSING):
        log.warning("%s: %s (%s)", where, result.status, result.message)
    else:
        log.info("%s: %s (%.2fs)", where, result.status, result.seconds)


def _visit(state: _ItemState, stage: Stage) -> StageResult:
    job = state.job
    item = job.item.name
    selected = stage.name in job.selected
    try:
        input_hashes = _input_hashes(state, stage)
    except _Blocked as blocked:
        reason = str(blocked)
        state.unavailable[stage.name] = "skipped" if selected else "missing"
        if selected:
            state.manifest.set(stage.name, StageRecord(status="skipped", error=reason))
            return StageResult(item, stage.name, StageStatus.SKIPPED, 0.0, reason)
        return StageResult(item, stage.name, StageStatus.MISSING, 0.0, reason)
    except ArtifactError as exc:  # an item input is absent or unreadable: the item's fault
        if selected:
            return _fail(state, stage, None, None, 0.0, exc, with_traceback=False)
        state.unavailable[stage.name] = "missing"
        return StageResult(item, stage.name, StageStatus.MISSING, 0.0, str(exc))

    cfg = job.configs[stage.name]
    key = stage_key(stage, cfg, input_hashes)
    record = state.manifest.get(stage.name)
    miss = cache_miss_reason(record, key, stage, job.item_dir, debug=job.debug and selected)
    if selected and job.force:
        miss = "forced"
    if miss is None:
        state.hashes.update({a: r.sha256 for a, r in record.outputs.items()})
        return StageResult(item, stage.name, StageStatus.CACHED, 0.0)
    if not selected:
        state.unavailable[stage.name] = "not cached"
        return StageResult(item, stage.name, StageStatus.MISSING, 0.0,
                           f"not selected to run, and not cached: {miss}")
    log.info("%s/%s: running (%s)", item, stage.name, miss)
    return _execute(state, stage, cfg, key)


def _input_hashes(state: _ItemState, stage: Stage) -> dict[str, str]:
    """Content hash of each input.

    Raises _Blocked when an upstream stage's outputs are unavailable, ArtifactError when an
    item input is absent or unreadable.
    """
    job = state.job
    for up in job.graph.parents(stage.name):
        if up in state.unavailable:
            raise _Blocked(f"upstream stage {up!r} {state.unavailable[up]}")
    hashes = {}
    for artifact in stage.inputs:
        if artifact not in state.hashes and job.graph.producer(artifact) is None:
            # An item input: hashed once per item, when a stage first needs it.
            path = job.item.inputs.get(artifact)
            if path is not None:
                state.hashes[artifact] = sha256_file(Path(path))
            elif artifact in job.graph.optional_item_inputs:
                state.hashes[artifact] = ABSENT_INPUT  # the stage gets None
            else:
                raise ArtifactError(f"item {job.item.name!r} has no input {artifact!r} "
                                    f"(it has: {sorted(job.item.inputs)})")
        hashes[artifact] = state.hashes[artifact]
    return hashes


def _load_input(state: _ItemState, artifact: str) -> Any:
    # Always from disk, even right after the upstream stage wrote it: a stage then sees the
    # same objects whether its upstream ran now or was cached (e.g. json tuples -> lists).
    job = state.job
    kind = job.graph.artifact_kind(artifact)
    producer = job.graph.producer(artifact)
    if producer is None:
        path = job.item.inputs.get(artifact)
        if path is None:  # an optional item input this item lacks (checked by _input_hashes)
            return None
        return read_artifact(Path(path), kind)
    return read_artifact(artifact_path(job.item_dir, producer, artifact, kind), kind)


def _clean_stage_dir(stage_dir: Path) -> None:
    for stray in stage_dir.glob("*.tmp-*"):
        stray.unlink(missing_ok=True)
    # Old debug files would otherwise sit next to new outputs and look current.
    shutil.rmtree(stage_dir / DEBUG_DIR, ignore_errors=True)


def _split_outputs(stage: Stage, produced: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    if not isinstance(produced, Mapping):
        raise TypeError(f"stage {stage.name!r}: run() must return a dict with keys "
                        f"{sorted(stage.outputs)}, got {type(produced).__name__}")
    missing = sorted(set(stage.outputs) - set(produced))
    unknown = sorted(set(produced) - set(stage.outputs) - set(stage.debug_outputs))
    if missing or unknown:
        raise KeyError(f"stage {stage.name!r}: run() returned {sorted(produced)}; "
                       f"missing outputs {missing}, undeclared outputs {unknown}")
    debug = {k: v for k, v in produced.items() if k in stage.debug_outputs}
    return {k: produced[k] for k in stage.outputs}, debug


def _made(objects: Mapping[str, Any]) -> dict[str, Any]:
    """Debug outputs with the callables called (made only when written), None left out."""
    made = {k: v() if callable(v) else v for k, v in objects.items()}
    return {k: v for k, v in made.items() if v is not None}


def _write_outputs(job: ItemJob, stage: Stage, objects: Mapping[str, Any],
                   kinds: Mapping[str, str], debug: bool) -> dict[str, OutputRecord]:
    records = {}
    for artifact, obj in objects.items():
        path = artifact_path(job.item_dir, stage.name, artifact, kinds[artifact], debug)
        try:
            digest = write_artifact(path, kinds[artifact], obj)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"stage {stage.name!r} output {artifact!r}: {exc}") from exc
        records[artifact] = OutputRecord(path.relative_to(job.item_dir).as_posix(), digest)
    return records


def _execute(state: _ItemState, stage: Stage, cfg: Any, key: str) -> StageResult:
    job = state.job
    state.manifest.drop(stage.name)
    _clean_stage_dir(job.item_dir / stage.name)
    started_at = datetime.now(UTC).isoformat(timespec="seconds")
    t0 = time.perf_counter()
    try:
        inputs = {artifact: _load_input(state, artifact) for artifact in stage.inputs}
        outputs, debug_objects = _split_outputs(stage, stage.run(inputs, cfg))
        records = _write_outputs(job, stage, outputs, stage.outputs, debug=False)
        debug_records = (_write_outputs(job, stage, _made(debug_objects), stage.debug_outputs,
                                        True) if job.debug else {})
    except Exception as exc:  # noqa: BLE001 -- any stage error is recorded, the run goes on
        return _fail(state, stage, key, started_at, time.perf_counter() - t0, exc)
    seconds = time.perf_counter() - t0
    state.manifest.set(stage.name, StageRecord(
        status="done", key=key, version=stage.version, outputs=records,
        debug_outputs=debug_records, debug=job.debug, started_at=started_at, seconds=seconds))
    state.hashes.update({a: r.sha256 for a, r in records.items()})
    return StageResult(job.item.name, stage.name, StageStatus.RAN, seconds)


def _fail(state: _ItemState, stage: Stage, key: str | None, started_at: str | None,
          seconds: float, exc: Exception, with_traceback: bool = True) -> StageResult:
    message = f"{type(exc).__name__}: {exc}"
    trace = traceback.format_exc() if with_traceback else None
    state.unavailable[stage.name] = "failed"
    state.manifest.set(stage.name, StageRecord(
        status="failed", key=key, version=stage.version, started_at=started_at,
        seconds=seconds, error=message, traceback=trace))
    if trace:
        log.error("%s/%s raised:\n%s", state.job.item.name, stage.name, trace.rstrip())
    return StageResult(state.job.item.name, stage.name, StageStatus.FAILED, seconds, message)
