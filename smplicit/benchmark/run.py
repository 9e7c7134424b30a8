"""Run the pipeline on a condition's input in a child process and read what it cost."""

from __future__ import annotations

import os
import platform
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["PipelineRun", "fit_seconds_per_person", "machine_info", "run_pipeline"]

ROOT = Path(__file__).resolve().parents[2]
_FIT_LINE = re.compile(r"person (\d+): (\d+) garments fitted in ([0-9.]+) s")
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass(frozen=True)
class PipelineRun:
    """One ``run_pipeline.py`` child process."""

    returncode: int
    seconds: float
    """Wall time of the child, seconds."""
    peak_rss_mib: float
    """Its peak resident memory (``ru_maxrss`` of the child alone), MiB."""
    console: Path
    """Where its stdout and stderr went."""


def run_pipeline(images: Path, out: Path, overrides: tuple[str, ...], console: Path,
                 threads: int = 1) -> PipelineRun:
    """``python run_pipeline.py --images IMAGES --out OUT --force ...`` in a child process.

    ``--force``: every stage runs, so the times are the work's, not the cache's.
    threads: torch/OpenMP threads of the child (0: the libraries' default). One thread keeps
    the times of runs comparable when other jobs share the cores: two OpenMP threads on two
    busy cores ran the pipeline 3.5x slower than one.
    """
    env = dict(os.environ)
    if threads > 0:
        env.update({name: str(threads) for name in _THREAD_VARIABLES})
    command = [sys.executable, str(ROOT / "run_pipeline.py"), "--images", str(images), "--out",
               str(out), "--force", "--no-progress", *overrides]
    console.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(console, "wb") as sink:
        child = subprocess.Popen(command, cwd=ROOT, env=env, stdout=sink,
                                 stderr=subprocess.STDOUT)
        # wait4 gives this child's own rusage (RUSAGE_CHILDREN would be the max over all
        # children so far).
        _, status, usage = os.wait4(child.pid, 0)
        child.returncode = os.waitstatus_to_exitcode(status)
    return PipelineRun(child.returncode, time.perf_counter() - t0, usage.ru_maxrss / 1024.0,
                       console)


def fit_seconds_per_person(out: Path) -> list[float]:
    """Seconds ``fit_garments`` took per person (its log lines "person N: K garments fitted
    in X s"), from the newest log of ``out/logs``."""
    logs = sorted((out / "logs").glob("*.log"))
    if not logs:
        return []
    return [float(m.group(3)) for m in _FIT_LINE.finditer(logs[-1].read_text(errors="replace"))]


def machine_info(threads: int) -> dict:
    """The machine the benchmark ran on (the compute precision is added per run)."""
    import torch

    from smplicit.core.precision import machine_fingerprint

    return {"cpu": machine_fingerprint()["cpu"], "cores": os.cpu_count(), "threads": threads or None,
            "torch": torch.__version__, "python": platform.python_version(),
            "numpy": np.__version__}
