"""The text table of cluster evaluations that the CLI prints."""

from __future__ import annotations

import numpy as np

from smplicit.evaluation.cluster import ClusterEvaluation
from smplicit.evaluation.config import MAIN_MEASURE

__all__ = ["format_table"]


def format_table(results: list[ClusterEvaluation]) -> str:
    lines = []
    for r in results:
        main = MAIN_MEASURE.get(r.cluster, "min_y")
        lines.append(f"== {r.cluster}  ({r.weights})")
        lines.append(f"{'seed':>6} {'kind':<14} {'res':>4} {'chamfer':>8} {'pred>true':>9} "
                     f"{'true>pred':>9} {'udf L1':>7} {'faces':>7} {main + ' t/p':>13}")
        for s in r.reconstruction:
            lines.append(f"{s.seed:>6} {s.kind:<14} {s.resolution:>4} {s.chamfer_mm:>8.2f} "
                         f"{s.pred_to_true_mm:>9.2f} {s.true_to_pred_mm:>9.2f} "
                         f"{s.udf_l1_mm:>7.2f} {s.faces:>7} "
                         f"{getattr(s.cover_true, main):>6.2f}/"
                         f"{getattr(s.cover_pred, main):<6.2f}")
        for res, m in r.reconstruction_summary.items():
            lines.append(f"  mean @{res}: chamfer {m['chamfer_mm']:.2f} mm (median "
                         f"{m['chamfer_mm_median']:.2f}, max {m['chamfer_mm_max']:.2f}), "
                         f"pred->true {m['pred_to_true_mm']:.2f}, true->pred "
                         f"{m['true_to_pred_mm']:.2f}, empty {m['empty']}")
        if r.validity is not None:
            v = r.validity
            lines.append(f"  validity: {v.valid_fraction:.0%} of {v.n} random codes valid on the "
                         f"raw mesh, {v.valid_fraction_delivered:.0%} on the delivered mesh, "
                         f"{v.valid_fraction_shell:.0%} with nested sheets as one "
                         f"({v.empty} empty; median largest component "
                         f"{np.median(v.largest_component):.2f} raw, "
                         f"{np.median(v.largest_component_delivered):.2f} delivered)")
        for d in r.directions:
            fmt = lambda xs, p=2: " ".join(f"{x:+.{p}f}" if np.isfinite(x) else "  nan"
                                           for x in xs)
            lines.append(f"  pc{d.component} (std {d.std:.3f}) steps {fmt(d.steps, 0)}")
            lines.append(f"      arms  {fmt(d.arms)}")
            lines.append(f"      legs  {fmt(d.legs)}")
            lines.append(f"      min_y {fmt(d.min_y)}")
            mono = "" if d.main_monotone is None else (
                f"; {d.main_measure}: monotone {d.main_monotone}, range {d.main_range:.2f}, "
                f"passes {d.main_passes}")
            lines.append(f"      controls: {', '.join(d.controls) or 'nothing clear'}{mono}")
        t = r.timing
        lines.append("  timing: " + ", ".join(f"{k} {v:.1f}" for k, v in t.items()))
    return "\n".join(lines)
