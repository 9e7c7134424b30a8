"""The run index: which items a run over ``OUT`` has finished, kept as an append-only log.

``OUT/index/<name>.jsonl`` holds one JSON line per finished item (``name`` is ``all``, or
``shard-I-of-N`` for ``--shard I/N``, so that concurrent shards never share a file). The
driver appends a line, flushes and fsyncs it as each item comes back from its worker, so a
killed driver loses at most the items still in flight, and a torn last line (a kill during
the write) is skipped on reading. Nothing is ever rewritten in place except by ``compact``,
which replaces the file atomically.

An item is *finished* for a run when its latest line says every stage completed, carries
the run's ``item_fingerprint`` (the plan, the stage versions and configs, and each input
file's path, size and modification time), and its manifest and outputs still have the size
and modification time they had then. A resumed run then skips the item with a few stat
calls, without hashing its inputs and outputs; any change to those (or ``--force``) sends
the item back to its worker, where the manifest's content-hashed cache decides what really
reruns. (An edit that keeps a file's size and mtime fools the index, not the cache: delete
``OUT/index`` or pass ``--force`` to have everything checked by content.)
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .artifacts import atomic_write_bytes

__all__ = ["INDEX_DIR", "IndexEntry", "RunIndex", "item_fingerprint", "parse_shard",
           "shard_of"]

log = logging.getLogger("pipeline.index")

INDEX_DIR = "index"
_COMPACT_RATIO = 2  # rewrite a log holding more than this many lines per item


@dataclass(frozen=True)
class IndexEntry:
    """One finished item, as the driver saw it come back.

    Attributes:
        item: the item's name.
        fingerprint: ``item_fingerprint`` of the run that finished it.
        complete: every stage of the plan ran or was cached (none failed, skipped, missing).
        statuses: stage -> status of that run.
        seconds: wall seconds the item's job took in its worker.
        finished_at: ISO time (UTC) the driver recorded it.
        node: ``host:pid`` of the worker process.
        peak_rss_mb: that worker process's peak resident memory so far, in MiB.
        files: path relative to the item folder -> [size, mtime_ns] of its manifest and
            outputs when it finished.
    """

    item: str
    fingerprint: str
    complete: bool
    statuses: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0
    finished_at: str = ""
    node: str = ""
    peak_rss_mb: float | None = None
    files: dict[str, list[int]] = field(default_factory=dict)


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` -> (I, N) with 0 <= I < N (Slurm's array task id can be passed as I)."""
    try:
        index, count = (int(part) for part in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard must be I/N (e.g. 0/4), got {text!r}") from None
    if count < 1 or not 0 <= index < count:
        raise ValueError(f"--shard {text!r}: need 0 <= I < N")
    return index, count


def shard_of(name: str, count: int) -> int:
    """The shard (0..count-1) of item ``name``: a hash of the name alone, so the split does
    not depend on the listing order or on which other items exist."""
    digest = hashlib.sha256(name.encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "big") % count


def item_fingerprint(plan: Iterable[str], versions: Mapping[str, str],
                     configs: Mapping[str, Any], inputs: Mapping[str, Path],
                     debug: bool) -> str:
    """What makes a finished item still finished: the plan, stage versions and significant
    configs (``cache.significant_config``), the debug flag, and each input's path, size and mtime (not its content:
    hashing every image of a large dataset on each resume is what the index avoids)."""
    files = {}
    for name, path in sorted(inputs.items()):
        try:
            st = os.stat(path)
            files[name] = [str(path), st.st_size, st.st_mtime_ns]
        except OSError:
            files[name] = [str(path), None, None]
    text = json.dumps({"plan": list(plan), "versions": dict(versions), "configs": configs,
                       "inputs": files, "debug": debug}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class RunIndex:
    """The index files of ``OUT/index``: reads all of them, appends to one.

    Args:
        out_dir: the run's output folder.
        name: the file this process appends to (``all`` or ``shard-I-of-N``).
    """

    def __init__(self, out_dir: Path, name: str = "all"):
        self.folder = Path(out_dir) / INDEX_DIR
        self.path = self.folder / f"{name}.jsonl"
        self.entries: dict[str, IndexEntry] = {}
        self._lines = 0  # lines in this process's file
        self._own: set[str] = set()  # items with a line in this process's file
        self._file = None

    @staticmethod
    def name_for(shard: tuple[int, int] | None) -> str:
        return "all" if shard is None else f"shard-{shard[0]}-of-{shard[1]}"

    def load(self) -> RunIndex:
        """Read every index file of the folder; the latest line per item wins."""
        if self.folder.is_dir():
            paths = sorted(self.folder.glob("*.jsonl"))
            for path in [p for p in paths if p != self.path] + [self.path]:
                self._read(path)
        return self

    def _read(self, path: Path) -> None:
        if not path.is_file():
            return
        with open(path, encoding="utf-8") as f:
            for number, line in enumerate(f, 1):
                try:
                    entry = IndexEntry(**json.loads(line))
                except (ValueError, TypeError):
                    # A kill mid-append leaves a torn last line; anything else is damage.
                    log.warning("%s:%d: unreadable index line skipped", path, number)
                    continue
                self.entries[entry.item] = entry
                if path == self.path:
                    self._lines += 1
                    self._own.add(entry.item)

    def finished(self, item: str, fingerprint: str, item_dir: Path) -> IndexEntry | None:
        """The entry that makes ``item`` finished for ``fingerprint``, else None: complete,
        same fingerprint, and its manifest and outputs in ``item_dir`` still of the size and
        modification time they had (a stat each; a changed file sends the item back to its
        worker, whose cache compares content)."""
        entry = self.entries.get(item)
        if entry is None or not entry.complete or entry.fingerprint != fingerprint:
            return None
        if not entry.files:
            return None
        for name, stat in entry.files.items():
            try:
                st = (item_dir / name).stat()
            except OSError:
                return None
            if [st.st_size, st.st_mtime_ns] != list(stat):
                return None
        return entry

    def append(self, entry: IndexEntry) -> None:
        """Add ``entry`` durably: one line, flushed and fsynced before returning."""
        if self._file is None:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 -- kept open
            if self._file.tell() and not self._ends_with_newline():
                self._file.write("\n")  # end a torn line, so this entry starts on its own
        self._file.write(json.dumps(asdict(entry), sort_keys=True) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        self.entries[entry.item] = entry
        self._lines += 1
        self._own.add(entry.item)

    def _ends_with_newline(self) -> bool:
        with open(self.path, "rb") as f:
            f.seek(-1, os.SEEK_END)
            return f.read(1) == b"\n"

    def compact(self) -> None:
        """Rewrite this process's file with one line per item when old lines dominate it
        (atomically; other shards' files are left alone)."""
        if self._lines <= _COMPACT_RATIO * max(len(self._own), 1):
            return
        self.close()
        text = "".join(json.dumps(asdict(self.entries[k]), sort_keys=True) + "\n"
                       for k in sorted(self._own))
        atomic_write_bytes(self.path, text.encode("utf-8"))
        self._lines = len(self._own)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
