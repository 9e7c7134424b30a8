"""Fitting the body and its garments to a 3D scan (paper section 4.3).

    from smplicit.scan import ScanFitConfig, fit_scan, load_scan, write_scan_fit

    result = fit_scan(SMPLicit(), load_scan("scan.npz"), ScanFitConfig())
    write_scan_fit(result, Path("out"))

Modules: ``fit`` (config, result, ``fit_scan``, outputs), ``io`` (reading scans, labels,
joints), ``search`` and ``body`` (body), ``assign`` (labels), ``outfit``, ``garment``,
``targets``, ``cut``, ``pull`` (codes), ``joint`` (joint stage), ``surface`` (surface step,
distances), ``cli`` (``python -m smplicit.cli.fit_scan``, also ``python -m smplicit.cli.fit_scan``).
See ``docs/scan_fitting.md``.

The names below are loaded on first use, so that importing a light submodule (``io``, the
CLI's ``--help``) does not import torch and the whole fit.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_EXPORTS = {
    "RESULT_FORMAT": "fit",
    "GarmentResult": "fit",
    "ScanFitConfig": "fit",
    "ScanFitResult": "fit",
    "fit_scan": "fit",
    "result_json": "fit",
    "write_scan_fit": "fit",
    "Scan": "io",
    "load_joints": "io",
    "load_labels": "io",
    "load_scan": "io",
    "AssignConfig": "assign",
    "BodyFitConfig": "body",
    "CoverageConfig": "cut",
    "GarmentFitConfig": "garment",
    "JointFitConfig": "joint",
    "SurfaceStepConfig": "surface",
    "TargetConfig": "targets",
}

__all__ = [
    "RESULT_FORMAT",
    "AssignConfig",
    "BodyFitConfig",
    "CoverageConfig",
    "GarmentFitConfig",
    "GarmentResult",
    "JointFitConfig",
    "Scan",
    "ScanFitConfig",
    "ScanFitResult",
    "SurfaceStepConfig",
    "TargetConfig",
    "fit_scan",
    "load_joints",
    "load_labels",
    "load_scan",
    "result_json",
    "write_scan_fit",
]

if TYPE_CHECKING:
    from smplicit.scan.assign import AssignConfig
    from smplicit.scan.body import BodyFitConfig
    from smplicit.scan.cut import CoverageConfig
    from smplicit.scan.fit import (
        RESULT_FORMAT,
        GarmentResult,
        ScanFitConfig,
        ScanFitResult,
        fit_scan,
        result_json,
        write_scan_fit,
    )
    from smplicit.scan.garment import GarmentFitConfig
    from smplicit.scan.io import Scan, load_joints, load_labels, load_scan
    from smplicit.scan.joint import JointFitConfig
    from smplicit.scan.surface import SurfaceStepConfig
    from smplicit.scan.targets import TargetConfig


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
