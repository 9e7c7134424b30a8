"""Images per minute of whole pipeline runs: 1 local worker, 2 local workers, Ray local.

    python benchmarks/bench_batch.py [--images 8] [--seed 700] [--max-people 3]
        [--runs serial,pool,ray] [--work DIR]

Makes ``--images`` synthetic scenes once (``smplicit.synth.scenes``, a development seed), then
runs ``run_pipeline.py`` on them from scratch once per row, in a subprocess, and prints a
markdown table:
- wall seconds of the whole command (start-up, Anny, Ray's start and stop included) and
  images per minute from it;
- speed-up over the 1-worker row;
- peak resident memory per worker process (``getrusage`` in the worker, from the run index);
- the slowest Anny model build in any worker (about 1 s when the on-disk cache is shared,
  about a minute when a worker has to write it).
Rows: ``serial`` (1 process, torch's threads on every core), ``serial1`` (the same held to
one thread: what each of two workers gets), ``pool`` (``--workers 2``, a process pool, one
thread each), ``ray`` (``--workers 2 --executor ray``: a local Ray of 2 CPUs).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.index import RunIndex

RUNS = {"serial": [], "serial1": [], "pool": ["--workers", "2"],
        "ray": ["--workers", "2", "--executor", "ray"]}
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def make_scenes(work: Path, count: int, seed: int, max_people: int) -> Path:
    data = work / f"scenes-{count}-{seed}-{max_people}"
    if not (data / "images").is_dir() or len(list((data / "images").iterdir())) < count:
        shutil.rmtree(data, ignore_errors=True)
        subprocess.run([sys.executable, "-m", "smplicit.synth.scenes", "--out", str(data),
                        "--num", str(count), "--seed", str(seed), "--prefix", "batch",
                        "--max-people", str(max_people), "--no-gt-meshes"],
                       check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return data


def run_once(data: Path, out: Path, extra: list[str], env: dict[str, str] | None = None
             ) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "run_pipeline.py", "--images", str(data / "images"),
                           "--out", str(out), "--no-progress", *extra], cwd=ROOT,
                          capture_output=True, text=True, check=False,
                          env={**os.environ, **(env or {})})
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        print(proc.stdout[-2000:], proc.stderr[-2000:], file=sys.stderr)
    entries = list(RunIndex(out).load().entries.values())
    peak: dict[str, float] = {}
    for e in entries:
        peak[e.node] = max(peak.get(e.node, 0.0), e.peak_rss_mb or 0.0)
    log = "\n".join(p.read_text() for p in (out / "logs").glob("run-*.log"))
    builds = [float(s) for s in re.findall(r"Anny model built in ([0-9.]+) s", log)]
    return {"rc": proc.returncode, "wall_s": wall, "images": len(entries),
            "complete": sum(e.complete for e in entries), "peak_mb": peak,
            "anny_build_s": max(builds) if builds else None, "workers": len(peak)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=8)
    ap.add_argument("--seed", type=int, default=700, help="development seeds only (< 1000)")
    ap.add_argument("--max-people", type=int, default=3)
    ap.add_argument("--runs", default="serial,serial1,pool,ray")
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "bench_batch")
    args = ap.parse_args()
    data = make_scenes(args.work, args.images, args.seed, args.max_people)
    print(f"cpu: {os.cpu_count()} cores; {args.images} images, up to {args.max_people} "
          f"people each (seed {args.seed})")
    rows = {}
    for name in args.runs.split(","):
        rows[name] = run_once(data, args.work / f"out-{name}", RUNS[name],
                              ONE_THREAD if name == "serial1" else None)
        print(f"{name}: {json.dumps(rows[name])}", flush=True)
    base = rows.get("serial")
    print("\n| run | wall s | images/min | vs 1 worker | complete | peak MB per worker |"
          " slowest Anny build s |")
    print("|---|---|---|---|---|---|---|")
    for name, row in rows.items():
        rate = 60.0 * row["images"] / row["wall_s"]
        speed = f"{base['wall_s'] / row['wall_s']:.2f}x" if base else "-"
        peaks = ", ".join(f"{v:.0f}" for v in sorted(row["peak_mb"].values()))
        build = "-" if row["anny_build_s"] is None else f"{row['anny_build_s']:.1f}"
        print(f"| {name} | {row['wall_s']:.1f} | {rate:.2f} | {speed} | "
              f"{row['complete']}/{args.images} | {peaks} | {build} |")


if __name__ == "__main__":
    main()
