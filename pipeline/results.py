"""What a run reports: one ``StageResult`` per item and stage, gathered in a ``RunSummary``."""

from __future__ import annotations

import enum
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

__all__ = ["RunSummary", "StageResult", "StageStatus"]


class StageStatus(str, enum.Enum):
    """Outcome of one stage for one item in one run."""

    RAN = "ran"  # computed now, outputs written
    CACHED = "cached"  # outputs of an earlier run are valid for the current key
    FAILED = "failed"  # run() or writing its outputs raised; see error and the manifest
    SKIPPED = "skipped"  # selected, but an upstream stage failed or is missing
    MISSING = "missing"  # not selected (--stage/--from/--until) and not cached, yet needed

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class StageResult:
    """One stage of one item: its status, the seconds this run spent on it, and why."""

    item: str
    stage: str
    status: StageStatus
    seconds: float = 0.0
    message: str | None = None  # the error, or why it was skipped / is missing


@dataclass(frozen=True)
class RunSummary:
    """All results of a run, in item order then topological stage order."""

    results: tuple[StageResult, ...]
    out_dir: Path
    log_file: Path
    seconds: float

    def status(self, item: str, stage: str) -> StageStatus | None:
        """Status of ``stage`` for ``item``; None if the run did not consider that stage."""
        for result in self.results:
            if result.item == item and result.stage == stage:
                return result.status
        return None

    def by_item(self) -> dict[str, dict[str, StageResult]]:
        table: dict[str, dict[str, StageResult]] = {}
        for result in self.results:
            table.setdefault(result.item, {})[result.stage] = result
        return table

    def with_status(self, status: StageStatus) -> tuple[StageResult, ...]:
        return tuple(r for r in self.results if r.status == status)

    def counts(self) -> dict[str, int]:
        return dict(Counter(r.status.value for r in self.results))

    @property
    def failed_items(self) -> tuple[str, ...]:
        """Items with a failed, skipped or missing stage: their outputs are incomplete."""
        bad = {StageStatus.FAILED, StageStatus.SKIPPED, StageStatus.MISSING}
        return tuple(dict.fromkeys(r.item for r in self.results if r.status in bad))

    @property
    def ok(self) -> bool:
        return not self.failed_items

    @property
    def exit_code(self) -> int:
        """What a CLI should exit with: 0 when every item completed, else 1."""
        return 0 if self.ok else 1

    def table(self) -> str:
        """A plain-text item x stage table of statuses."""
        stages = list(dict.fromkeys(r.stage for r in self.results))
        rows = [["item", *stages]]
        for item, row in self.by_item().items():
            rows.append([item, *(str(row[s].status) if s in row else "-" for s in stages)])
        widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
        return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip()
                         for row in rows)
