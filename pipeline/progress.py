"""Progress of a run over many items: counts, throughput and an estimated end.

Throughput counts only the items that did work in this run: items the index already had
finished come back at once and would make the estimate absurdly optimistic.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from datetime import datetime, timedelta

__all__ = ["Progress"]


@dataclass
class Progress:
    """Counts of a run of ``total`` items, updated as items come back.

    Attributes:
        total: items this run will report on (finished earlier ones included).
        done: items back so far (including ``already`` and ``failed``).
        already: items skipped because an earlier run had finished them.
        failed: items with a stage that failed, was skipped or missing.
    """

    total: int
    done: int = 0
    already: int = 0
    failed: int = 0
    _t0: float = field(default_factory=time.monotonic)
    _first_work: float | None = None  # when the first item that did work came back

    def update(self, worked: bool, ok: bool) -> None:
        """One item came back; ``worked``: it was sent to a worker (not finished earlier)."""
        self.done += 1
        self.already += not worked
        self.failed += not ok
        if worked and self._first_work is None:
            self._first_work = time.monotonic()

    @property
    def worked(self) -> int:
        return self.done - self.already

    def per_minute(self) -> float | None:
        """Items per minute over the items that did work, since the run started."""
        elapsed = time.monotonic() - self._t0
        if self.worked == 0 or elapsed <= 0:
            return None
        return 60.0 * self.worked / elapsed

    def eta_seconds(self) -> float | None:
        rate = self.per_minute()
        if rate is None:
            return None
        return 60.0 * (self.total - self.done) / rate

    def line(self) -> str:
        """``12/200 images (1 failed, 4 finished earlier); 2.3 images/min; ETA 01:23 (1h22m)``"""
        parts = [f"{self.done}/{self.total} images"]
        notes = [f"{self.failed} failed"] if self.failed else []
        if self.already:
            notes.append(f"{self.already} finished earlier")
        if notes:
            parts[0] += f" ({', '.join(notes)})"
        rate, eta = self.per_minute(), self.eta_seconds()
        if rate is not None:
            parts.append(f"{rate:.2f} images/min")
        if eta is not None and self.done < self.total:
            end = datetime.now() + timedelta(seconds=eta)
            parts.append(f"ETA {end:%H:%M} ({_duration(eta)})")
        return "; ".join(parts)


def _duration(seconds: float) -> str:
    minutes = round(seconds / 60)
    if minutes < 1:
        return f"{int(seconds)}s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m"
