"""A Ray run killed twice, then resumed: is every image accounted for, and nothing redone?

    python benchmarks/kill_resume.py [--images 200] [--seed 800] [--max-people 1]
        [--work DIR] [--executor ray] [--workers 2] [OVERRIDE ...]

1. Makes ``--images`` synthetic scenes (``smplicit.synth.scenes``, a development seed).
2. Starts ``run_pipeline.py --executor ray --workers 2`` and SIGKILLs the driver once half the
   images are in the run index.
3. Starts it again; once a few more images are done, SIGKILLs one Ray worker process in the
   middle of an image (a process named ``ray::_ray_task``).
4. Lets that run finish, then prints what the run logs and files say:
   - images in ``results.csv`` and in the index, against the images given;
   - (image, stage) pairs that ran to completion in one run and were started again in a
     later one (recomputed work: should be 0), and pairs interrupted and rerun;
   - the worker kill's retry, from the log.
Overrides (``STAGE.KEY=VALUE``) go to every run, e.g. a cheaper ``render_check.spp=4``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def index_items(out: Path) -> list[str]:
    lines = []
    for path in (out / "index").glob("*.jsonl") if (out / "index").is_dir() else ():
        for line in path.read_text().splitlines():
            try:
                lines.append(json.loads(line)["item"])
            except ValueError:
                continue
    return lines


def ray_task_pids() -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if cmdline.startswith(b"ray::_ray_task"):
                pids.append(int(entry.name))
    return pids


def start(cmd: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(cmd, cwd=ROOT, stdout=open(log, "a"),
                            stderr=subprocess.STDOUT)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=200)
    ap.add_argument("--seed", type=int, default=800, help="development seeds only (< 1000)")
    ap.add_argument("--max-people", type=int, default=1)
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "kill_resume")
    ap.add_argument("--executor", default="ray")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    data, out = args.work / "data", args.work / "out"
    if not (data / "images").is_dir() or len(list((data / "images").iterdir())) < args.images:
        shutil.rmtree(data, ignore_errors=True)
        subprocess.run([sys.executable, "-m", "smplicit.synth.scenes", "--out", str(data),
                        "--num", str(args.images), "--seed", str(args.seed), "--prefix", "kr",
                        "--max-people", str(args.max_people), "--no-gt-meshes"],
                       check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    shutil.rmtree(out, ignore_errors=True)
    console = args.work / "console.txt"
    console.unlink(missing_ok=True)
    cmd = [sys.executable, "run_pipeline.py", "--images", str(data / "images"), "--out",
           str(out), "--no-progress", "--workers", str(args.workers), "--executor",
           args.executor, *args.overrides]
    t0 = time.monotonic()

    # 1. Kill the driver half-way.
    proc = start(cmd, console)
    while len(set(index_items(out))) < args.images // 2:
        if proc.poll() is not None:
            sys.exit(f"the first run exited early ({proc.returncode}); see {console}")
        time.sleep(0.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    at_kill = len(set(index_items(out)))
    print(f"driver killed at {time.monotonic() - t0:.0f} s with {at_kill} images in the index",
          flush=True)

    # 2. Resume; kill one worker mid-image.
    proc = start(cmd, console)
    killed_worker = None
    while proc.poll() is None:
        if killed_worker is None and len(set(index_items(out))) >= at_kill + 5:
            pids = ray_task_pids()
            if pids:
                killed_worker = pids[0]
                os.kill(killed_worker, signal.SIGKILL)
                print(f"worker {killed_worker} killed at {time.monotonic() - t0:.0f} s with "
                      f"{len(set(index_items(out)))} images in the index", flush=True)
        time.sleep(0.5)
    print(f"resumed run exited {proc.returncode} at {time.monotonic() - t0:.0f} s", flush=True)

    # 3. Account.
    images = sorted(p.stem for p in (data / "images").iterdir())
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    in_results = {r["image"] for r in rows}
    index = index_items(out)
    finished: dict[tuple[str, str], int] = {}  # (item, stage) -> run log where it ran
    started: set[tuple[str, str]] = set()
    recomputed, interrupted, retried_in_run = [], set(), set()
    logs = sorted((out / "logs").glob("run-*.log"))
    for number, log in enumerate(logs):
        started_here: set[tuple[str, str]] = set()
        for line in log.read_text().splitlines():
            if m := re.search(r" ([\w.-]+)/(\w+): running \(", line):
                key = (m[1], m[2])
                if key in finished:
                    recomputed.append((key, finished[key], number))
                elif key in started:
                    interrupted.add(key)
                    if key in started_here:  # twice in one run: the task was retried
                        retried_in_run.add(key)
                started.add(key)
                started_here.add(key)
            if m := re.search(r" ([\w.-]+)/(\w+): ran \(", line):
                finished.setdefault((m[1], m[2]), number)
    print(f"\nimages given: {len(images)}")
    print(f"images in results.csv: {len(in_results & set(images))} (missing "
          f"{sorted(set(images) - in_results)[:10]}); rows by status: "
          f"{dict(Counter(r['status'] for r in rows))}")
    print(f"images in the index: {len(set(index))} ({len(index)} lines; "
          f"{sum(v > 1 for v in Counter(index).values())} images with more than one line)")
    print(f"stage runs: {len(finished)} (image, stage) pairs completed; recomputed after "
          f"completing: {len(recomputed)} {recomputed[:5]}; started again after an "
          f"interruption: {len(interrupted)} {sorted(interrupted)[:6]}")
    print(f"worker killed: {killed_worker}; stages started twice within one run (a retried "
          f"task): {sorted(retried_in_run)}; run logs: {len(logs)}; "
          f"total {time.monotonic() - t0:.0f} s")


if __name__ == "__main__":
    main()
