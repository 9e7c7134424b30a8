"""The Runner: runs a graph over items, with caching, selection, logging and parallel items.

On-disk layout under ``OUT``::

    OUT/config.resolved.yaml                 the stage configs of the latest run
    OUT/logs/run-<timestamp>.log             one log per run (config, every stage, errors)
    OUT/index/all.jsonl                      finished items, appended as they finish
                                             (``shard-I-of-N.jsonl`` for --shard I/N)
    OUT/<item>/manifest.json                 per-stage status, cache key, output hashes
    OUT/<item>/<stage>/<artifact>.<ext>      stage outputs
    OUT/<item>/<stage>/debug/<artifact>.<ext>  debug outputs (--debug only)

Two runs on the same ``OUT`` at the same time are supported only as disjoint shards
(``--shard I/N``); otherwise their workers would queue on the items' locks.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml
from tqdm import tqdm

from .artifacts import atomic_write_bytes
from .cache import significant_config
from .config import to_dict
from .executors import make_executor
from .graph import Graph, check_name
from .index import IndexEntry, RunIndex, item_fingerprint, shard_of
from .item_job import Item, ItemJob, ItemOutcome, run_item
from .progress import Progress
from .results import RunSummary, StageResult, StageStatus

__all__ = ["RESOLVED_CONFIG_NAME", "Item", "RunOptions", "Runner"]

log = logging.getLogger("pipeline.runner")

RESOLVED_CONFIG_NAME = "config.resolved.yaml"
_RESERVED_ITEM_NAMES = {"logs"}
LOGGED_PACKAGES = ("pipeline", "stages")
"""Loggers whose INFO lines go to the run log by default: the runner's and the stages'."""
_LOG_FORMAT = "%(asctime)s %(levelname)s [%(processName)s] %(name)s: %(message)s"


@dataclass(frozen=True)
class RunOptions:
    """How to run; none of these change what a stage computes, so none enter cache keys.

    Attributes:
        stage: run only this stage; its upstream must be cached.
        from_stage: run this stage and everything downstream; upstream must be cached.
        until: run this stage and everything upstream, nothing downstream.
        force: rerun the selected stages even when cached.
        only: run only these items (by name); None = all.
        debug: also write the stages' debug outputs (and rerun stages that lack them).
        workers: item-level parallelism; 1 runs in this process.
        executor: "local" (serial or process pool) or "ray".
        ray_address: the Ray cluster to join (None: a local Ray of ``workers`` CPUs).
        cpus_per_image: CPUs (and threads) of each image's Ray task.
        shard: (I, N): run only the items whose name hashes to shard I of N.
        progress: tqdm bars; None = only when stderr is a terminal.
        progress_every_s: on a non-terminal stderr, a progress line at most this often.
    """

    stage: str | None = None
    from_stage: str | None = None
    until: str | None = None
    force: bool = False
    only: tuple[str, ...] | None = None
    debug: bool = False
    workers: int = 1
    executor: str = "local"
    ray_address: str | None = None
    cpus_per_image: float = 1.0
    shard: tuple[int, int] | None = None
    progress: bool | None = None
    progress_every_s: float = 60.0


class Runner:
    """Runs ``graph`` over ``items``, writing under ``out_dir``.

    Args:
        graph: the validated stage graph.
        out_dir: the output folder (created if needed).
        items: the items, as found by discovery; names must be unique folder names.
        configs: stage name -> config instance; stages left out get ``config_cls()``.
        options: selection, force, debug, parallelism.
        facts: what the caller measured about this machine (e.g. the compute precision
            chosen), logged at the start of every run.
        log_packages: loggers whose INFO lines go to the run log (in every worker too).

    Raises:
        ValueError: bad item names, ``only`` naming unknown items, configs of the wrong type.
        GraphError: ``stage``/``from_stage``/``until`` naming unknown stages.
    """

    def __init__(self, graph: Graph, out_dir: Path, items: Sequence[Item],
                 configs: Mapping[str, Any] | None = None, options: RunOptions | None = None,
                 facts: Mapping[str, Any] | None = None,
                 log_packages: Sequence[str] = LOGGED_PACKAGES):
        self.graph = graph
        self.log_packages = tuple(log_packages)
        self.facts = dict(facts or {})
        self.out_dir = Path(out_dir)
        self.options = options or RunOptions()
        if self.options.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.options.workers}")
        self.configs = self._resolve_configs(configs or {})
        self.items = self._select_items(items)
        self.selected = graph.select(self.options.stage, self.options.from_stage,
                                     self.options.until)
        self.plan = graph.required(self.selected)

    def _resolve_configs(self, configs: Mapping[str, Any]) -> dict[str, Any]:
        unknown = sorted(set(configs) - set(self.graph.names))
        if unknown:
            raise ValueError(f"configs given for unknown stages {unknown}; "
                             f"stages: {list(self.graph.names)}")
        resolved = {}
        for stage in self.graph.stages:
            cfg = configs.get(stage.name)
            if cfg is None:
                cfg = stage.config_cls()
            elif not isinstance(cfg, stage.config_cls):
                raise ValueError(f"config of stage {stage.name!r} must be a "
                                 f"{stage.config_cls.__name__}, got {type(cfg).__name__}")
            resolved[stage.name] = cfg
        return resolved

    def _select_items(self, items: Sequence[Item]) -> list[Item]:
        names = [item.name for item in items]
        for name in names:
            check_name("item name", name, dots=True)
            if name in _RESERVED_ITEM_NAMES:
                raise ValueError(f"item name {name!r} is reserved (it is a folder of OUT)")
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"item names must be unique; repeated: {duplicates}")
        for item in items:
            extra = sorted(set(item.inputs) - set(self.graph.item_inputs))
            if extra:
                log.warning("item %r provides inputs %s that no stage declares", item.name,
                            extra)
        selected = list(items)
        if self.options.only is not None:
            unknown = sorted(set(self.options.only) - set(names))
            if unknown:
                shown = names if len(names) <= 20 else [*names[:20], "..."]
                raise ValueError(f"--only names unknown items {unknown}; items: {shown}")
            selected = [item for item in selected if item.name in self.options.only]
        if self.options.shard is not None:
            index, count = self.options.shard
            selected = [item for item in selected if shard_of(item.name, count) == index]
        return selected

    # -- running -----------------------------------------------------------------------------

    def run(self) -> RunSummary:
        """Run the plan for every item; never raises for a stage failure (see the summary)."""
        t0 = time.perf_counter()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        log_file = self._new_log_file()
        handler, saved_levels = _attach_log_file(log_file, self.log_packages)
        try:
            self._save_resolved_config(log_file)
            results = self._run_items(log_file)
            summary = RunSummary(tuple(results), self.out_dir, log_file,
                                 time.perf_counter() - t0)
            log.info("done in %.1fs: %s\n%s", summary.seconds, summary.counts(), summary.table())
        finally:
            _detach_log_file(handler, saved_levels)
        return summary

    def _new_log_file(self) -> Path:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S-%f")  # microseconds: runs can be quick
        path = self.out_dir / "logs" / f"run-{stamp}.log"
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def _save_resolved_config(self, log_file: Path) -> None:
        configs = {name: to_dict(cfg) for name, cfg in self.configs.items()}
        text = yaml.safe_dump(configs, sort_keys=False)
        header = (f"# Resolved stage configs of the run logged in logs/{log_file.name}\n"
                  "# (usable as --config for a later run)\n")
        atomic_write_bytes(self.out_dir / RESOLVED_CONFIG_NAME, (header + text).encode())
        log.info("run of %s over %d items; plan %s (selected %s); options %s\nconfig:\n%s",
                 self.graph, len(self.items), list(self.plan), list(self.selected),
                 dataclasses.asdict(self.options), text.rstrip())
        for name, value in self.facts.items():
            log.info("%s: %s", name, value)

    def _run_items(self, log_file: Path) -> list[StageResult]:
        progress = self.options.progress
        if progress is None:
            progress = sys.stderr.isatty()
        serial = self.options.workers == 1 and self.options.executor == "local"
        index = RunIndex(self.out_dir, RunIndex.name_for(self.options.shard)).load()
        versions = {name: self.graph.stage(name).version for name in self.plan}
        plain_configs = {name: significant_config(self.graph.stage(name), self.configs[name])
                         for name in self.plan}  # what enters the stages' cache keys
        fingerprints = {item.name: item_fingerprint(self.plan, versions, plain_configs,
                                                    item.inputs, self.options.debug)
                        for item in self.items}
        by_index: dict[int, list[StageResult]] = {}
        todo: list[tuple[int, Item]] = []
        for position, item in enumerate(self.items):
            entry = None if self.options.force else index.finished(
                item.name, fingerprints[item.name], self.out_dir / item.name)
            if entry is not None:
                by_index[position] = [StageResult(item.name, s, StageStatus.CACHED, 0.0)
                                      for s in self.plan]
            else:
                todo.append((position, item))
        counts = Progress(len(self.items))
        for _ in by_index:
            counts.update(worked=False, ok=True)
        if by_index:
            log.info("%d of %d items finished in earlier runs (index %s): not sent to "
                     "workers", len(by_index), len(self.items), index.folder)
        jobs = (ItemJob(
            graph=self.graph, item=item, item_dir=self.out_dir / item.name,
            configs=self.configs, plan=self.plan, selected=frozenset(self.selected),
            force=self.options.force, debug=self.options.debug,
            progress=progress and serial,  # nested bars from several processes would garble
        ) for _, item in todo)
        executor = make_executor(min(self.options.workers, max(len(todo), 1)),
                                 self.options.executor,
                                 initializer=_init_worker_logging,
                                 initargs=(str(log_file), self.log_packages),
                                 ray_address=self.options.ray_address,
                                 cpus_per_item=self.options.cpus_per_image)
        ticker = _Ticker(progress and not sys.stderr.isatty(), self.options.progress_every_s)
        bar = tqdm(total=len(self.items), initial=len(by_index), desc="images", unit="image",
                   disable=not (progress and sys.stderr.isatty()))
        try:
            for k, outcome in executor.map_unordered(run_item, jobs):
                position, item = todo[k]
                results = self._results_of(item, outcome)
                by_index[position] = results
                ok = all(r.status in (StageStatus.RAN, StageStatus.CACHED) for r in results)
                counts.update(worked=True, ok=ok)
                if isinstance(outcome, ItemOutcome):
                    index.append(IndexEntry(
                        item=item.name, fingerprint=fingerprints[item.name], complete=ok,
                        statuses={r.stage: r.status.value for r in results},
                        seconds=round(outcome.seconds, 3),
                        finished_at=datetime.now().astimezone().isoformat(timespec="seconds"),
                        node=outcome.node, peak_rss_mb=outcome.peak_rss_mb,
                        files=outcome.files))
                line = counts.line()
                log.info("%s: %s; %s", item.name, "done" if ok else "incomplete", line)
                bar.set_postfix_str(f"{counts.failed} failed" if counts.failed else "")
                bar.update(1)
                ticker.maybe_print(line)
        finally:
            bar.close()
            index.compact()
            index.close()
        return [r for position in sorted(by_index) for r in by_index[position]]

    def _results_of(self, item: Item, outcome: ItemOutcome | BaseException
                    ) -> list[StageResult]:
        if isinstance(outcome, ItemOutcome):
            return outcome.results
        # The job itself broke (worker died, unpicklable stage): every stage of this item
        # counts as failed, the other items are unaffected.
        message = f"item job crashed: {type(outcome).__name__}: {outcome}"
        log.error("%s: %s", item.name, message, exc_info=outcome)
        return [StageResult(item.name, s, StageStatus.FAILED, 0.0, message) for s in self.plan]


class _Ticker:
    """Progress lines on stderr when it is not a terminal (a batch job's log), throttled."""

    def __init__(self, enabled: bool, every_s: float):
        self.enabled, self.every_s = enabled, every_s
        self._last = time.monotonic()

    def maybe_print(self, line: str) -> None:
        now = time.monotonic()
        if self.enabled and now - self._last >= self.every_s:
            print(f"progress: {line}", file=sys.stderr, flush=True)
            self._last = now


# -- logging ---------------------------------------------------------------------------------


def _attach_log_file(path: Path, packages: Sequence[str], node: str | None = None
                     ) -> tuple[logging.Handler, dict[str, int]]:
    """Send INFO records of the ``packages``' loggers (and warnings of any) to ``path``; a
    worker's lines carry its ``node`` (host and process id)."""
    handler = logging.FileHandler(path, mode="a", encoding="utf-8")
    fmt = _LOG_FORMAT if node is None else _LOG_FORMAT.replace(
        "[%(processName)s]", f"[{node.replace('%', '%%')} %(processName)s]")
    handler.setFormatter(logging.Formatter(fmt))
    handler.setLevel(logging.INFO)
    logging.getLogger().addHandler(handler)
    saved = {}
    for name in packages:
        logger = logging.getLogger(name)
        saved[name] = logger.level
        if logger.level == logging.NOTSET or logger.level > logging.INFO:
            logger.setLevel(logging.INFO)
    return handler, saved


def _detach_log_file(handler: logging.Handler, saved_levels: dict[str, int]) -> None:
    logging.getLogger().removeHandler(handler)
    handler.close()
    for name, level in saved_levels.items():
        logging.getLogger(name).setLevel(level)


def _init_worker_logging(log_file: str, packages: Sequence[str] = LOGGED_PACKAGES) -> None:
    """Worker initializer (process pool, Ray): the worker logs to the run's file too (append
    mode), each line tagged with its host and process id."""
    import socket

    _attach_log_file(Path(log_file), packages, node=f"{socket.gethostname()}:{os.getpid()}")
