"""results.md: the benchmark's tables, and the deltas against an earlier results.json."""

from __future__ import annotations

import json
from pathlib import Path

from smplicit.evaluation.scenes import GROUPS

__all__ = ["METRICS", "compare", "load_results", "markdown"]

# (key, label, format) of the main table's rows, in order; {angle} rows repeat per angle.
METRICS: tuple[tuple[str, str, str], ...] = (
    ("iou_parse", "IoU, input view vs the parse (render_check)", "{:.3f}"),
    ("iou_input_truth", "IoU, input view vs the true garments", "{:.3f}"),
    ("iou_heldout_{angle}", "IoU, held-out {angle}° view", "{:.3f}"),
    ("iou_heldout_{angle}_translated",
     "IoU, held-out {angle}° view, people translated onto the true bodies", "{:.3f}"),
    ("chamfer_mm", "3D distance, mm (a missing garment counts {missing} mm)", "{:.1f}"),
    ("chamfer_mm_matched", "3D distance of the fitted garments only, mm", "{:.1f}"),
    ("coverage", "coverage (true garments fitted)", "{:.3f}"),
    ("num_missing", "missing garments", "{:.0f}"),
    ("num_extra", "extra fitted garments (no true one in their group)", "{:.0f}"),
    ("num_unmeshed", "fitted garments without a mesh", "{:.0f}"),
    ("body_vertex_mm", "body 3D vertex error, mm (after the alignment)", "{:.1f}"),
    ("body_px_estimate", "body 2D vertex error, estimate, px", "{:.2f}"),
    ("body_px_refined", "body 2D vertex error, refined, px", "{:.2f}"),
    ("align_scale", "alignment: scale", "{:.3f}"),
    ("align_rotation_deg", "alignment: rotation, degrees", "{:.2f}"),
    ("align_translation_mm", "alignment: shift of the body centroid, mm", "{:.0f}"),
    ("align_depth_mm", "alignment: ... of which along the camera axis, mm (signed)", "{:.0f}"),
    ("align_across_mm", "alignment: ... of which across it, mm", "{:.0f}"),
    ("parse_changed_fraction", "parse pixels changed by the corruption", "{:.3f}"),
    ("fit_seconds_per_person", "garment fit per person, s (mean)", "{:.1f}"),
    ("fit_seconds_per_person_max", "garment fit per person, s (max)", "{:.1f}"),
    ("stage_seconds_per_person", "all stages per person, s", "{:.1f}"),
    ("native_stage_seconds_per_person", "... the same scenes in the native layout, s",
     "{:.1f}"),
    ("stage_seconds_vs_native", "... ratio of the two", "{:.2f}x"),
    ("pipeline_seconds", "pipeline wall time, s", "{:.0f}"),
    ("peak_memory_mib", "pipeline peak memory, MiB", "{:.0f}"),
    ("num_images", "images", "{:.0f}"),
    ("num_people", "people", "{:.0f}"),
    ("num_true_garments", "true garments", "{:.0f}"),
)
GROUP_METRICS = ("iou_input_truth", "iou_heldout_90", "chamfer_mm", "coverage")


def load_results(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read benchmark results ({exc})") from exc
    if not str(data.get("format", "")).startswith("smplicit-benchmark/"):
        raise ValueError(f"{path}: not a benchmark results.json (format "
                         f"{data.get('format')!r})")
    return data


def _rows(results: dict) -> list[tuple[str, str, str]]:
    rows = []
    for key, label, fmt in METRICS:
        if "{angle}" in key:
            rows += [(key.format(angle=f"{a:g}"), label.format(angle=f"{a:g}"), fmt)
                     for a in results["heldout_angles"]]
        else:
            rows.append((key, label.format(missing=f"{results['missing_penalty_mm']:g}"), fmt))
    return rows


def _cell(value, fmt: str) -> str:
    return "–" if value is None else fmt.format(value)


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return (["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            + ["| " + " | ".join(r) + " |" for r in rows])


def compare(new: dict, old: dict) -> dict[str, dict[str, float]]:
    """condition -> metric -> new - old, for every numeric metric both results have."""
    out = {}
    for cond, entry in new["conditions"].items():
        before = old.get("conditions", {}).get(cond, {}).get("metrics", {})
        deltas = {k: v - before[k] for k, v in entry.get("metrics", {}).items()
                  if isinstance(v, (int, float)) and isinstance(before.get(k), (int, float))}
        if deltas:
            out[cond] = deltas
    return out


def _delta(value: float, fmt: str) -> str:
    text = fmt.format(value)
    return text if text.startswith("-") else "+" + text


def markdown(results: dict, deltas: dict | None = None, compared_to: str | None = None) -> str:
    """The results.md text of a results.json dict."""
    conds = list(results["conditions"])
    metrics = {c: results["conditions"][c].get("metrics", {}) for c in conds}
    m = results["machine"]
    out = [f"# Benchmark, suite `{results['suite']}`", "",
           f"Scenes from the reserved seeds (>= {results['reserved_seed_start']}, used only by "
           "this command): " + "; ".join(
               f"{c} {results['conditions'][c].get('seeds')}" for c in conds) + ".",
           (f"Machine: {m.get('cpu')}, {m.get('cores')} cores, {m.get('threads') or 'default'} "
            f"thread(s) per pipeline process, torch {m.get('torch')}, precision `auto` = "
            f"{m.get('precision') or 'not recorded'} here (overrides may force another). "
            "Pipeline overrides: "
            f"{' '.join(results['overrides']) or 'none (default parameters)'}. "
            f"Wall time {results['wall_seconds']:.0f} s"
            + (f" (the suite is meant to take at most {results['budget_minutes']:g} min on "
               "2 cores)." if results.get("budget_minutes") else ".")), ""]
    if results.get("partial"):
        out += [f"**Partial run** ({results['partial']}): not the suite's figures.", ""]
    failed = {c: e["error"] for c, e in results["conditions"].items() if e.get("error")}
    if failed:
        out += ["Failed conditions: " + "; ".join(f"{c}: {e}" for c, e in failed.items()), ""]
    rows = [[label] + [_cell(metrics[c].get(key), fmt) for c in conds]
            for key, label, fmt in _rows(results) if any(key in metrics[c] for c in conds)]
    out += _table(["metric"] + conds, rows) + [""]
    for key in GROUP_METRICS:
        label = next((lab for k, lab, _ in _rows(results) if k == key), key)
        fmt = next((f for k, _, f in _rows(results) if k == key), "{:.3f}")
        rows = [[g] + [_cell(metrics[c].get(f"{key}/{g}"), fmt) for c in conds] for g in GROUPS]
        out += [f"Per layer group: {label}", ""] + _table(["group"] + conds, rows) + [""]
    accounted = {c: results["conditions"][c].get("detections") for c in conds}
    if any(accounted.values()):
        keys = ("detections", "fitted", "merged", "left_out", "unaccounted", "fitted_twice")
        rows = [[k] + [str((accounted[c] or {}).get(k, "–")) for c in conds] for k in keys]
        out += ["Body detections and what became of them", ""] + _table(
            ["detections"] + conds, rows) + [""]
        maps = {c: results["conditions"][c].get("instance_maps") for c in conds}
        for c, variants in maps.items():
            if variants:
                out += [f"Instance maps of `{c}`: " + "; ".join(
                    f"{k}: {v}" for k, v in variants.items()) + ".", ""]
    missing = [[c, x["item"], str(x["person"]), x["garment"]]
               for c in conds for x in results["conditions"][c].get("missing", [])]
    out += [f"Missing garments ({len(missing)})", ""]
    out += (_table(["condition", "image", "person", "true garment"], missing) if missing
            else ["none"]) + [""]
    if results.get("bars"):
        out += ["Bars", ""] + _table(["condition", "bar", "value", "passed"], [
            [b["condition"], b["bar"], _cell(b["value"], "{:.3f}"), "yes" if b["passed"] else
             "**no**"] for b in results["bars"]]) + [""]
    if deltas is not None:
        out += [f"Compared with `{compared_to}` (new − old)", ""]
        rows = [[label] + [_delta(deltas[c][key], fmt) if key in deltas.get(c, {}) else "–"
                           for c in conds]
                for key, label, fmt in _rows(results) if any(key in deltas.get(c, {})
                                                             for c in conds)]
        out += _table(["metric"] + conds, rows) + [""]
    return "\n".join(out)
