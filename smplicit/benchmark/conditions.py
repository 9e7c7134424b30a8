"""One benchmark condition generated, run and scored; the suite's bars checked on the results.

The command around it is ``smplicit.cli.benchmark``.
"""

from __future__ import annotations

import json
import logging
import time
import traceback
from dataclasses import replace
from pathlib import Path

import numpy as np

from smplicit.benchmark.data import generate_condition
from smplicit.benchmark.run import fit_seconds_per_person, run_pipeline
from smplicit.benchmark.score import Scoring, score_condition
from smplicit.benchmark.suites import ConditionSpec, Suite

__all__ = ["RESULTS_FORMAT", "account_detections", "check_bars", "native_twin", "run_condition"]

RESULTS_FORMAT = "smplicit-benchmark/1"
log = logging.getLogger("smplicit.benchmark")


def _stage_seconds(run_dir: Path) -> float:
    """All stages' seconds of a run, every image (its summary.json)."""
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    return sum((summary.get("timings") or {}).get("stage_seconds_total", {}).values())


def _timings(run_dir: Path, pipeline, metrics: dict) -> None:
    fits = fit_seconds_per_person(run_dir)
    metrics["fit_seconds_per_person"] = float(np.mean(fits)) if fits else None
    metrics["fit_seconds_per_person_max"] = max(fits) if fits else None
    total = _stage_seconds(run_dir)
    people = metrics.get("num_people") or 0
    metrics["stage_seconds_per_person"] = total / people if people and total else None
    metrics["pipeline_seconds"] = pipeline.seconds
    metrics["peak_memory_mib"] = pipeline.peak_rss_mib


def _detection(entry: dict) -> int:
    """The detection a person entry came from (native estimates: its id - 1)."""
    k = entry.get("detection_index")
    return int(entry["id"]) - 1 if k is None else int(k)


def account_detections(input_dir: Path, run_dir: Path) -> dict[str, int]:
    """Every body detection of the input, and what became of it: fitted (kept by
    ``person_masks``), merged (a FrankMocap repeat), left out (with a reason, by any stage).
    ``unaccounted`` counts the detections the run lists nowhere; ``fitted_twice`` the
    detections behind two fitted people."""
    from smplicit.formats.fileio import read_artifact
    from smplicit.formats.safe_pickle import load_pickle

    counts = {"detections": 0, "fitted": 0, "merged": 0, "left_out": 0, "unaccounted": 0,
              "fitted_twice": 0}
    for image in sorted((input_dir / "images").iterdir()):
        name = image.stem
        pickle_path = input_dir / "smpl_prediction" / f"{name}_prediction_result.pkl"
        if pickle_path.is_file():
            entries = load_pickle(pickle_path)["pred_output_list"]
            detections = set(range(len(entries)))
        else:
            native = json.loads((input_dir / "body_estimates" / f"{name}.json").read_text())
            detections = {int(p["id"]) - 1 for p in native["people"]}
        counts["detections"] += len(detections)
        item = run_dir / name
        try:
            estimated = read_artifact(item / "body_registration" / "estimated_bodies.json",
                                      "json")
            bodies = read_artifact(item / "body_refinement" / "bodies.json", "json")
        except Exception:  # noqa: BLE001 -- an image the run did not get through
            counts["unaccounted"] += len(detections)
            continue

        fitted = [_detection(p) for p in bodies["people"]]
        merged = {int(e["detection_index"]) for e in estimated.get("merged_detections", [])}
        left = ({int(e["detection_index"]) for e in estimated.get("unusable_detections", [])}
                | {_detection(e) for e in estimated.get("dropped", [])}
                | {_detection(e) for e in bodies.get("left_out", [])})
        counts["fitted"] += len(set(fitted))
        counts["fitted_twice"] += len(fitted) - len(set(fitted))
        counts["merged"] += len(merged)
        counts["left_out"] += len(left)
        counts["unaccounted"] += len(detections - set(fitted) - merged - left)
    return counts


def _precision(run_dir: Path) -> dict | None:
    path = run_dir / "summary.json"
    if not path.is_file():
        return None
    return (json.loads(path.read_text()).get("machine") or {}).get("precision")


def run_condition(suite: Suite, spec: ConditionSpec, root: Path, body, threads: int,
                  max_images: int | None = None) -> dict:
    """Generate, run and score one condition; its results.json entry (``error`` set when
    something failed, with whatever could be scored)."""
    t0 = time.perf_counter()
    entry: dict = {"error": None}
    try:
        data = generate_condition(suite, spec, root / "data", body, max_images)
        entry.update(seeds=data.seeds, failed_seeds=data.failed_seeds)
        log.info("%s: %d scenes (seeds %s) in %.0f s; running the pipeline", spec.name,
                 len(data.seeds), data.seeds, time.perf_counter() - t0)
        run_dir = root / "run"
        pipeline = run_pipeline(data.input / "images", run_dir, suite.overrides,
                                root / "pipeline.log", threads)
        entry["returncode"] = pipeline.returncode
        if pipeline.returncode != 0:
            entry["error"] = (f"the pipeline exited with {pipeline.returncode} (its output: "
                              f"{pipeline.console})")
        log.info("%s: pipeline done in %.0f s (exit %d); scoring", spec.name, pipeline.seconds,
                 pipeline.returncode)
        score = score_condition(data.truth, run_dir, body,
                                Scoring(spec.alignment, suite.heldout_angles, suite.samples),
                                pictures=root / "views")
        _timings(run_dir, pipeline, score.metrics)
        if data.corruption:
            score.metrics["parse_changed_fraction"] = float(np.mean(
                [c["changed_fraction"] for c in data.corruption.values()]))
        if spec.time_native:
            _time_native(suite, spec, root / "native", body, threads, max_images, score.metrics)
        entry.update(metrics=score.metrics, missing=score.missing, extra=score.extra,
                     unmeshed=score.unmeshed, garments=score.garments, views=score.views,
                     alignment=score.alignment, corruption=data.corruption,
                     instance_maps=data.instance_maps, precision=_precision(run_dir),
                     detections=account_detections(data.input, run_dir))
    except Exception as exc:  # noqa: BLE001 -- one condition's failure is reported, not raised
        entry["error"] = f"{type(exc).__name__}: {exc}"
        entry["traceback"] = traceback.format_exc()
        log.error("%s failed: %s", spec.name, entry["traceback"])
    entry["seconds"] = time.perf_counter() - t0
    return entry


def native_twin(spec: ConditionSpec) -> ConditionSpec:
    """The same scenes in the native layout: native body estimates (no repeats), instance
    maps as drawn, PNG images; parses and sizes as ``spec`` makes them."""
    return replace(spec, layout="native", repeats=False, instance_variants=False,
                   jpeg_quality=0, time_native=False)


def _time_native(suite: Suite, spec: ConditionSpec, root: Path, body, threads: int,
                 max_images: int | None, metrics: dict) -> None:
    """The condition's scenes again in the native layout (native body estimates, instance
    maps as drawn, PNG; the same parses), run but not scored: ``metrics`` gains their time
    per person and the condition's against it."""
    data = generate_condition(suite, native_twin(spec), root / "data", body, max_images)
    pipeline = run_pipeline(data.input / "images", root / "run", suite.overrides,
                            root / "pipeline.log", threads)
    people = metrics.get("num_people") or 0
    total = _stage_seconds(root / "run")
    native = total / people if people and total and pipeline.returncode == 0 else None
    metrics["native_stage_seconds_per_person"] = native
    own = metrics.get("stage_seconds_per_person")
    metrics["stage_seconds_vs_native"] = own / native if own and native else None
    log.info("%s: the same scenes in the native layout: %s s a person", spec.name,
             "?" if native is None else f"{native:.1f}")


def check_bars(suite: Suite, conditions: dict) -> list[dict]:
    """One row per (condition, bar) of ``suite.bars``."""
    bars = suite.bars
    if bars is None:
        return []
    rows = []
    for name, entry in conditions.items():
        m = entry.get("metrics", {})
        checks = [("pipeline completed", float(entry.get("returncode", 1) == 0), 1.0, ">="),
                  ("fitted garments without a mesh", m.get("num_unmeshed"), 0.0, "<="),
                  ("iou_parse", m.get("iou_parse"), bars.min_iou_parse, ">="),
                  ("iou_input_truth", m.get("iou_input_truth"), bars.min_iou_input_truth, ">="),
                  ("coverage", m.get("coverage"), bars.min_coverage, ">="),
                  ("chamfer_mm_matched", m.get("chamfer_mm_matched"), bars.max_chamfer_mm,
                   "<=")]
        for bar, value, limit, op in checks:
            passed = value is not None and (value >= limit if op == ">=" else value <= limit)
            rows.append({"condition": name, "bar": f"{bar} {op} {limit:g}", "value": value,
                         "passed": bool(passed)})
    return rows
