"""Compute precision per machine: bfloat16 only where this CPU runs it faster than float32.

torch's bfloat16 matmul is native on CPUs with AMX or AVX512-BF16 and emulated elsewhere: the
decoder's 256-wide layers ran 4.6x faster in bfloat16 on a 2-core Xeon with AMX, and 51x
slower on a 2-core AMD EPYC with AVX2 only. No default can assume either, so every precision
knob (``FitConfig.search_dtype``, ``FitConfig.nearest_dtype``, ``mesh_layers.band_dtype``,
``mesh_layers.projection_grad_dtype``) takes ``auto``: bfloat16 where a one-off probe finds it
faster here, float32 everywhere else.

The probe times the decoder's trunk shape (a chain of 256-wide linear + ReLU layers) in both
precisions. Its result is cached per machine in ``$SMPLICIT_CACHE_DIR`` (default
``~/.cache/smplicit-pipeline``), keyed by the CPU, the torch build and the variables that cap
torch's kernels (``ATEN_CPU_CAPABILITY``, ``ONEDNN_MAX_CPU_ISA``, ``MKL_ENABLE_INSTRUCTIONS``),
so a capped run never reuses an uncapped verdict.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

__all__ = [
    "DTYPE_CHOICES",
    "PrecisionProbe",
    "check_dtype_name",
    "machine_fingerprint",
    "probe_precision",
    "resolve_dtype",
    "resolved_name",
]

log = logging.getLogger(__name__)

DTYPE_CHOICES = ("auto", "float32", "bfloat16")
"""Values of every precision knob."""

PROBE_FORMAT = "smplicit-precision-probe/1"
CAP_VARIABLES = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS")
"""Environment variables that cap the kernels torch, oneDNN and MKL run (``.ci/run`` sets them
for its AVX2 pass)."""

BFLOAT16_MARGIN = 0.95
"""bfloat16 is chosen only when the probe takes less than this share of float32's time: a tie
goes to the exact precision, and a wrong pick costs at most 5 %."""

_PROBE_ROWS, _PROBE_WIDTH, _PROBE_LAYERS, _PROBE_REPEATS = 1024, 256, 3, 5
_MEMO: dict[str, PrecisionProbe] = {}


@dataclass(frozen=True)
class PrecisionProbe:
    """What the probe measured on this machine and what ``auto`` therefore means."""

    chosen: str
    """``float32`` or ``bfloat16``."""
    float32_ms: float
    """Best time of the probe's layer chain in float32, milliseconds."""
    bfloat16_ms: float
    """The same in bfloat16 (a lower bound when the first try already lost by 3x)."""
    machine: dict
    """``machine_fingerprint()``: what the cached verdict is valid for."""
    source: str = "probe"
    """``probe`` (measured in this process) or ``cache`` (read from the per-machine file)."""

    def describe(self) -> str:
        """One line for logs: the choice and the figures behind it."""
        return (f"compute precision auto = {self.chosen} (probe: float32 {self.float32_ms:.1f} ms, "
                f"bfloat16 {self.bfloat16_ms:.1f} ms; {self.machine.get('cpu', '?')}, "
                f"torch {self.machine.get('capability', '?')}; {self.source})")

    def to_dict(self) -> dict:
        return asdict(self)


@functools.cache
def _cpu_model_and_flags() -> tuple[str, tuple[str, ...]]:
    """(model name, the flags that decide bfloat16 speed) from /proc/cpuinfo where it exists;
    read once a process (every fitting step resolves its precision)."""
    model, flags = platform.processor() or platform.machine(), ()
    try:
        text = Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
    except OSError:
        return model, flags
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and value.strip():
            model = value.strip()
        elif key in ("flags", "Features") and not flags:
            wanted = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "bf16", "sve")
            flags = tuple(sorted(f for f in value.split() if f in wanted))
    return model, flags


def machine_fingerprint() -> dict:
    """What a probe result depends on: CPU model and bfloat16-relevant flags, torch version and
    the kernel level it dispatches to, the capping variables, and torch's thread count."""
    cpu, flags = _cpu_model_and_flags()
    try:
        capability = torch.backends.cpu.get_cpu_capability()
    except AttributeError:  # older builds have no such call
        capability = "unknown"
    return {
        "cpu": cpu,
        "flags": list(flags),
        "torch": torch.__version__,
        "capability": capability,
        "caps": {k: os.environ[k] for k in CAP_VARIABLES if k in os.environ},
        "threads": torch.get_num_threads(),
    }


def _fingerprint_key(fingerprint: dict) -> str:
    text = json.dumps(fingerprint, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def cache_dir() -> Path:
    """Folder of the per-machine probe files."""
    root = os.environ.get("SMPLICIT_CACHE_DIR")
    return Path(root) if root else Path.home() / ".cache" / "smplicit-pipeline"


def _time_chain(dtype: torch.dtype, repeats: int, give_up_ms: float | None) -> float:
    """Best milliseconds of a (rows, 256) input through 3 linear + ReLU layers in ``dtype``;
    stops after one timed try when that one is slower than ``give_up_ms``."""
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(_PROBE_ROWS, _PROBE_WIDTH, generator=gen).to(dtype)
    layers = [(torch.randn(_PROBE_WIDTH, _PROBE_WIDTH, generator=gen) / 16).to(dtype)
              for _ in range(_PROBE_LAYERS)]
    bias = torch.zeros(_PROBE_WIDTH, dtype=dtype)

    def run() -> None:
        h = x
        for w in layers:
            h = torch.relu(torch.addmm(bias, h, w))

    with torch.no_grad():
        run()  # warm-up: kernel selection, allocation
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            run()
            best = min(best, (time.perf_counter() - t0) * 1000)
            if give_up_ms is not None and best > give_up_ms:
                break
    return best


def _measure(fingerprint: dict) -> PrecisionProbe:
    fp32 = _time_chain(torch.float32, _PROBE_REPEATS, None)
    # A bfloat16 try 3x slower than float32 settles it (emulated kernels are 10-50x slower).
    bf16 = _time_chain(torch.bfloat16, _PROBE_REPEATS, give_up_ms=3 * fp32)
    chosen = "bfloat16" if bf16 < BFLOAT16_MARGIN * fp32 else "float32"
    return PrecisionProbe(chosen, round(fp32, 3), round(bf16, 3), fingerprint)


def _read_cached(path: Path, fingerprint: dict) -> PrecisionProbe | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if (not isinstance(data, dict) or data.get("format") != PROBE_FORMAT
            or data.get("machine") != fingerprint or data.get("chosen") not in DTYPE_CHOICES[1:]):
        return None
    return PrecisionProbe(data["chosen"], float(data["float32_ms"]), float(data["bfloat16_ms"]),
                          fingerprint, source="cache")


def _write_cached(path: Path, probe: PrecisionProbe) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
        tmp.write_text(json.dumps({"format": PROBE_FORMAT, **probe.to_dict()}, indent=1),
                       encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:  # a read-only home still gets a verdict, measured each process
        log.warning("precision probe not cached (%s): %s", path, exc)


def probe_precision(refresh: bool = False) -> PrecisionProbe:
    """This machine's ``auto`` verdict: from memory, else the per-machine cache file, else
    measured now (about 0.1-1.5 s) and cached. ``refresh`` measures again."""
    fingerprint = machine_fingerprint()
    key = _fingerprint_key(fingerprint)
    if not refresh and key in _MEMO:
        return _MEMO[key]
    path = cache_dir() / f"precision-{key}.json"
    probe = None if refresh else _read_cached(path, fingerprint)
    if probe is None:
        probe = _measure(fingerprint)
        _write_cached(path, probe)
        log.info("%s", probe.describe())
    _MEMO[key] = probe
    return probe


def check_dtype_name(name: str, field: str) -> None:
    """ValueError naming ``field`` unless ``name`` is one of ``DTYPE_CHOICES``."""
    if name not in DTYPE_CHOICES:
        raise ValueError(f"{field} must be one of {', '.join(DTYPE_CHOICES)}; got {name!r}")


def resolved_name(name: str) -> str:
    """``float32`` or ``bfloat16``: ``auto`` replaced by this machine's verdict."""
    check_dtype_name(name, "precision")
    return probe_precision().chosen if name == "auto" else name


def resolve_dtype(name: str) -> torch.dtype:
    """The torch dtype a precision knob's value names on this machine."""
    return getattr(torch, resolved_name(name))
