"""Time ``python -m smplicit.cli.edit`` on a reconstruction, one process per edit as a user runs it.

    python benchmarks/bench_edit.py RECON_DIR [--out DIR] [--repeat 2]

RECON_DIR is one image's pipeline output (e.g. ``out/demo/demo_0100`` after the Quickstart).
Each edit runs in a fresh process (imports, model load, the edit, the GLBs and one render
included); the table gives the wall time of the whole command, the parts ``edit.json``
reports, and the start-up before them (the imports: the wall time less ``edit.json``'s total,
which also holds loading the reconstruction and the body model). The edits are chosen from what the reconstruction holds (the first person's
garments).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def edits_for(recon: Path) -> list[tuple[str, list[str]]]:
    """(name, CLI arguments) of one edit of each kind, for the reconstruction's people."""
    params = json.loads((recon / "mesh_layers" / "parameters.json").read_text())
    people = {int(p["id"]): [g["class"] for g in p["garments"] if not g.get("empty")]
              for p in params["people"]}
    pid = min(people)
    garments = people[pid]
    top = next((g for g in ("upper", "coat") if g in garments), None)
    out = []
    if garments:
        out.append(("remove", ["--remove", f"{pid}:{garments[-1]}"]))
    if top:
        out.append(("swap for a prototype", ["--swap", f"{pid}:{top}=long-sleeves"]))
        out.append(("sleeve length", ["--move", f"{pid}:{top}:sleeve-length=-0.5"]))
    other = next((q for q in people if q != pid and top in people[q]), None)
    if top and other is not None:
        out.append(("swap for another person's", ["--swap", f"{pid}:{top}={other}"]))
    if "hair" not in garments:
        out.append(("add", ["--add", f"{pid}:short-hair"]))
    out.append(("shape", ["--shape", f"{pid}:height=0.9,weight=0.7"]))
    out.append(("re-pose", ["--pose", f"{pid}:walk"]))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recon", type=Path)
    ap.add_argument("--out", type=Path, default=None, help="default: a temporary folder")
    ap.add_argument("--repeat", type=int, default=2, help="runs per edit (the best is kept)")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_edit-"))
    print(f"{'edit':<28} {'wall s':>7} {'start s':>8} {'edit s':>7} {'write s':>8} "
          f"{'render s':>9}")
    for name, cli in edits_for(args.recon):
        best = None
        for k in range(args.repeat):
            target = out / f"{name.replace(' ', '_')}-{k}"
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "smplicit.cli.edit", str(args.recon), "--out",
                            str(target), *cli], check=True, capture_output=True)
            wall = time.perf_counter() - t0
            report = json.loads((target / "edit.json").read_text())
            row = (wall, wall - report["seconds"]["total"],
                   sum(e["seconds"] for e in report["edits"]),
                   report["seconds"]["write"], report["seconds"]["render"])
            best = row if best is None or row[0] < best[0] else best
        print(f"{name:<28} {best[0]:7.2f} {best[1]:8.2f} {best[2]:7.2f} {best[3]:8.2f} "
              f"{best[4]:9.2f}")
    print(f"outputs in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
