"""Where each person meets the floor: the people of one photo stand on one floor.

A person's contact point is their lowest surface point along world up (body or shoes). The
shared floor is the median of the people's contact heights (one person: their own), so a
person estimated too far away or too close, whose feet then float above or sink below the
others', shows as a gap. A check, not a correction: ``docs/experiments.md`` has why the floor
is not used to move people.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FloorContact", "floor_contacts"]


@dataclass(frozen=True)
class FloorContact:
    """One person's lowest point against the shared floor."""

    person: int
    point: tuple[float, float, float]
    """(3,) world position of their lowest vertex along up, metres."""
    gap_mm: float
    """Its height above the shared floor, mm: > 0 floats above it, < 0 sinks below it."""


def floor_contacts(people: dict[int, np.ndarray], up: np.ndarray,
                   ) -> tuple[float | None, list[FloorContact]]:
    """The shared floor's height along ``up`` (metres; None without people) and each person's
    contact with it, by id.

    Args:
        people: person id -> (V, 3) world vertices of what stands on the floor (the body,
            shoes); people without vertices are left out.
        up: (3,) world up (need not be unit).
    """
    up = np.asarray(up, np.float64)
    up = up / max(float(np.linalg.norm(up)), 1e-12)
    lowest = {}
    for pid, vertices in sorted(people.items()):
        v = np.asarray(vertices, np.float64).reshape(-1, 3)
        if len(v):
            k = int(np.argmin(v @ up))
            lowest[pid] = (v[k], float(v[k] @ up))
    if not lowest:
        return None, []
    floor = float(np.median([h for _, h in lowest.values()]))
    return floor, [FloorContact(pid, tuple(float(x) for x in p), 1000.0 * (h - floor))
                   for pid, (p, h) in lowest.items()]
