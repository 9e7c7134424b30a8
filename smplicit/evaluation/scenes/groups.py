"""Layer groups, the unit true and fitted garments are matched in, and what a miss costs."""

from __future__ import annotations

__all__ = ["GROUPS", "GROUP_OF", "MISSING_PENALTY_MM"]

GROUP_OF: dict[str, str] = {"upper": "upper+coat", "coat": "upper+coat", "pants": "pants",
                            "skirt": "skirt", "hair": "hair", "shoes": "shoes"}
"""Garment slot or layer -> its layer group, the unit true and fitted garments are matched in."""
GROUPS: tuple[str, ...] = ("upper+coat", "pants", "skirt", "hair", "shoes")
MISSING_PENALTY_MM = 100.0
"""3D distance a missing garment enters the with-missing mean at: about the distance of a
garment fitted on the wrong part of the body, so a miss never scores better than a poor fit."""
