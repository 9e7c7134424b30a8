"""Choose a Mitsuba variant that cannot kill this process; the only door to `import mitsuba`.

Why: Mitsuba's LLVM variants JIT-compile kernels through whatever libLLVM Dr.Jit loads, and
with LLVM 15 a kernel that uses `fminimum` makes LLVM *abort the whole process* ("Cannot
select: fminimum"); LLVM 14 is refused at import. Dr.Jit loads libLLVM when `drjit` is first
imported (measured), from `DRJIT_LIBLLVM_PATH` if set. So before mitsuba is imported here we

1. look for libLLVM >= 16 (`DRJIT_LIBLLVM_PATH` first, then the usual system paths),
2. run a tiny render with it in a *subprocess* (an abort there only fails the probe),
3. export `DRJIT_LIBLLVM_PATH` to the library that passed, and only then import mitsuba.

The verdict is cached for the process and, per library file and mitsuba/drjit version, in
`~/.cache/smplicit/mitsuba_variants.json`. If no JIT variant passes, `scalar_rgb` is used and
a warning says why. `SMPLICIT_MITSUBA_VARIANT=name` forces a variant without any probe (the
probe subprocess itself uses it; set it by hand only for a variant known to work).
"""

from __future__ import annotations

import glob
import json
import logging
import os
import re
import signal
import subprocess
import sys
import threading
from importlib import metadata
from pathlib import Path
from types import ModuleType

log = logging.getLogger(__name__)

DEFAULT_PREFER = ("llvm_ad_rgb", "scalar_rgb")
MIN_LLVM_VERSION = 16
FORCE_ENV = "SMPLICIT_MITSUBA_VARIANT"
LLVM_ENV = "DRJIT_LIBLLVM_PATH"
PROBE_TIMEOUT_S = 240.0
PROBE_OK = "SMPLICIT_MITSUBA_PROBE_OK"
PROBE_VERSION = 2  # bump when the probe or the scene features it exercises change
_LLVM_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM*.dylib",
    "/usr/local/opt/llvm/lib/libLLVM*.dylib",
)

_lock = threading.RLock()
_usable_cache: dict[str, tuple[bool, str]] = {}  # variant -> (usable, reason)
_selected: dict[tuple[str, ...], str] = {}


# -- libLLVM discovery ----------------------------------------------------------------------
def llvm_version(path: str) -> int | None:
    """Major version of a libLLVM file from its (resolved) name or folder, None if unknown."""
    for name in (os.path.basename(path), os.path.basename(os.path.realpath(path))):
        m = re.match(r"libLLVM(?:-(\d+)|\.so\.(\d+)|\.(\d+)\.dylib)", name)
        if m:
            return int(next(g for g in m.groups() if g))
    m = re.search(r"llvm[-@]?(\d+)", os.path.realpath(path))
    return int(m.group(1)) if m else None


def loaded_llvm() -> str | None:
    """The libLLVM already mapped into this process (Linux), None if none or unknown."""
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                path = line.split()[-1]
                if re.match(r"libLLVM[-.]", os.path.basename(path)):
                    return path
    except OSError:
        pass
    return None


def llvm_candidates() -> list[str]:
    """libLLVM shared libraries worth probing, best first: `DRJIT_LIBLLVM_PATH`, then the
    system ones with a known major version >= 16, newest first (unknown versions last)."""
    found: list[str] = []
    env = os.environ.get(LLVM_ENV)
    if env and os.path.isfile(env):
        found.append(env)
    globbed = [p for pat in _LLVM_GLOBS for p in glob.glob(pat) if not p.endswith(".a")]
    globbed.sort(key=lambda p: (-(llvm_version(p) or 0), len(p)))
    found += globbed
    out, seen = [], set()
    for path in found:
        real, ver = os.path.realpath(path), llvm_version(path)
        if real in seen or (ver is not None and ver < MIN_LLVM_VERSION):
            continue
        seen.add(real)
        out.append(path)
    return out


# -- probing ----------------------------------------------------------------------------------
def _versions() -> str:
    try:
        return f"mitsuba {metadata.version('mitsuba')}, drjit {metadata.version('drjit')}"
    except metadata.PackageNotFoundError:
        return "mitsuba ?"


def _cache_path() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(root) / "smplicit" / "mitsuba_variants.json"


def _cache_key(variant: str, lib: str | None) -> str:
    stamp = "-"
    if lib:
        st = os.stat(lib)  # follows links: the file actually loaded
        stamp = f"{os.path.realpath(lib)}:{st.st_size}:{st.st_mtime_ns}"
    return f"probe{PROBE_VERSION}|{variant}|{lib}|{stamp}|{_versions()}|{sys.executable}"


def _read_disk_cache() -> dict:
    try:
        return json.loads(_cache_path().read_text())
    except (OSError, ValueError):
        return {}


def _write_disk_cache(key: str, ok: bool, reason: str) -> None:
    path = _cache_path()
    try:
        data = _read_disk_cache()
        data[key] = {"ok": ok, "reason": reason}
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True))
        os.replace(tmp, path)
    except OSError as exc:  # a read-only home must not stop rendering
        log.debug("could not write %s: %s", path, exc)


def probe_variant(variant: str, llvm_lib: str | None = None,
                  timeout_s: float = PROBE_TIMEOUT_S) -> tuple[bool, str]:
    """Render a tiny scene with `variant` (and `llvm_lib` as libLLVM) in a subprocess that
    uses the project's own scene/render code. Returns (ok, reason); never raises."""
    env = dict(os.environ, **{FORCE_ENV: variant})
    pkg_root = str(Path(__file__).resolve().parents[2])  # importable without an install
    env["PYTHONPATH"] = os.pathsep.join(p for p in (pkg_root, env.get("PYTHONPATH")) if p)
    if llvm_lib:
        env[LLVM_ENV] = llvm_lib
    code = "from smplicit.render.variant import _probe_main; _probe_main()"
    try:
        proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                              text=True, timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired:
        return False, f"probe timed out after {timeout_s:.0f} s"
    except OSError as exc:
        return False, f"probe could not start: {exc}"
    if proc.returncode == 0 and PROBE_OK in proc.stdout:
        return True, "probe rendered"
    lines = (proc.stderr or proc.stdout).strip().splitlines()
    errors = [ln for ln in lines if re.search(r"error|cannot select", ln, re.IGNORECASE)]
    tail = " | ".join(errors[:2] + lines[-2:])[-500:]
    if proc.returncode < 0:
        try:
            name = signal.Signals(-proc.returncode).name
        except ValueError:
            name = f"signal {-proc.returncode}"
        return False, f"probe killed by {name}: {tail}"
    return False, f"probe exited {proc.returncode}: {tail}"


def _probe_main() -> None:
    """Subprocess body of `probe_variant`: both render passes on a tiny scene."""
    import numpy as np

    from smplicit.geometry.camera import Camera
    from smplicit.render.render import render_index, render_rgb
    from smplicit.render.scene import GroundPlane, RenderMesh, RenderSettings

    verts = np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], np.float32) * 0.3
    meshes = [RenderMesh("smooth", verts, np.array([[0, 1, 2]]), (0.8, 0.3, 0.2)),
              RenderMesh("flat", verts + (0.1, 0.0, -0.2), np.array([[0, 2, 1]]), smooth=False)]
    cam = Camera.look_at((0.2, 0.3, 1.5), (0, 0, 0), width=12, height=8)
    rgb = render_rgb(meshes, cam, RenderSettings(spp=4), ground=GroundPlane())
    rgb_bg = render_rgb(meshes, cam, RenderSettings(spp=2, background=(1.0, 1.0, 1.0)))
    idx = render_index(meshes, cam, backend="mitsuba")
    if rgb.shape != (8, 12, 3) or rgb_bg.shape != rgb.shape or idx.mesh_index.max() != 1:
        raise SystemExit("probe rendered wrong output")
    print(PROBE_OK, flush=True)


# -- selection --------------------------------------------------------------------------------
def _is_jit(variant: str) -> bool:
    return variant.startswith(("llvm_", "cuda_"))


def _check_jit_variant(variant: str, use_disk_cache: bool) -> tuple[bool, str]:
    if variant.startswith("llvm_"):
        if "drjit" in sys.modules:  # libLLVM is already chosen for this process
            lib = loaded_llvm()
            if lib is None:
                return False, "drjit was imported before this module; no libLLVM is mapped"
            ver = llvm_version(lib)
            if ver is not None and ver < MIN_LLVM_VERSION:
                return False, f"drjit was imported before this module with LLVM {ver} ({lib})"
            libs = [lib]
        else:
            libs = llvm_candidates()
            if not libs:
                return False, f"no libLLVM >= {MIN_LLVM_VERSION} found ({LLVM_ENV} or system)"
    else:
        libs = [None]
    disk = _read_disk_cache() if use_disk_cache else {}
    reasons = []
    for lib in libs:
        key = _cache_key(variant, lib)
        if key in disk:
            ok, why = bool(disk[key]["ok"]), f"{disk[key]['reason']} (cached)"
        else:
            ok, why = probe_variant(variant, lib)
            if use_disk_cache and not re.search("timed out|SIGKILL|could not start", why):
                _write_disk_cache(key, ok, why)
        if ok:
            if lib:
                os.environ[LLVM_ENV] = lib
            return True, f"{why} with {lib}" if lib else why
        reasons.append(f"{lib or variant}: {why}")
    return False, "; ".join(reasons)


def select_variant(prefer: tuple[str, ...] = DEFAULT_PREFER, use_disk_cache: bool = True) -> str:
    """First usable variant of `prefer`, verified without risking this process.

    Must run before anything else imports mitsuba/drjit (it does, if all mitsuba use goes
    through `get_mitsuba`). Logs a warning when the first preference is not usable and says
    why; raises RuntimeError if none is.
    """
    prefer = tuple(prefer)
    with _lock:
        if prefer in _selected:
            return _selected[prefer]
        forced = os.environ.get(FORCE_ENV)
        if forced:
            _selected[prefer] = forced
            return forced
        reasons = []
        for variant in prefer:
            ok, why = check_variant(variant, use_disk_cache)
            if ok:
                if reasons:
                    log.warning("Mitsuba variant %r used instead of %r: %s", variant, prefer[0],
                                "; ".join(reasons))
                else:
                    log.info("Mitsuba variant %r: %s", variant, why)
                _selected[prefer] = variant
                return variant
            reasons.append(f"{variant}: {why}")
        raise RuntimeError("no usable Mitsuba variant: " + "; ".join(reasons))


def check_variant(variant: str, use_disk_cache: bool = True) -> tuple[bool, str]:
    """(usable, reason) for one variant, cached for the process. Scalar variants only need
    to be compiled in; JIT variants must pass `probe_variant` in a subprocess."""
    with _lock:
        if variant in _usable_cache:
            return _usable_cache[variant]
        if os.environ.get(FORCE_ENV) == variant:
            verdict = (True, f"forced by {FORCE_ENV}")
        elif _is_jit(variant):
            verdict = _check_jit_variant(variant, use_disk_cache)
        else:
            verdict = (True, "scalar variant")
        if verdict[0]:
            try:
                mi = _import_mitsuba()
            except ImportError as exc:
                verdict = (False, f"mitsuba cannot be imported: {exc}")
            else:
                if variant not in mi.variants():
                    verdict = (False, f"not compiled into mitsuba {mi.__version__}")
        _usable_cache[variant] = verdict
        return verdict


def _import_mitsuba() -> ModuleType:
    """`import mitsuba`. If drjit is not loaded yet and no JIT variant has set
    DRJIT_LIBLLVM_PATH, point it at the best candidate first (not probed: loading libLLVM is
    harmless, compiling with it is what aborts), so that a scalar-first process does not pin
    an old libLLVM that would rule out the LLVM variant later."""
    if "drjit" not in sys.modules and not os.environ.get(FORCE_ENV):  # forced: env as given
        env = os.environ.get(LLVM_ENV)
        if not env or (llvm_version(env) or MIN_LLVM_VERSION) < MIN_LLVM_VERSION:
            candidates = llvm_candidates()
            if candidates:
                os.environ[LLVM_ENV] = candidates[0]
    import mitsuba

    return mitsuba


def get_mitsuba(variant: str | None = None) -> ModuleType:
    """The mitsuba module with `variant` set (default: `select_variant()`).

    An explicit JIT variant is verified like in `select_variant`; RuntimeError if unusable.
    Mitsuba's current variant is process-global: do not render with two variants from two
    threads at once.
    """
    with _lock:
        if variant is None:
            variant = select_variant()
        else:
            ok, why = check_variant(variant)
            if not ok:
                raise RuntimeError(f"Mitsuba variant {variant!r} is not usable here: {why}")
        mi = _import_mitsuba()

        if mi.variant() != variant:
            mi.set_variant(variant)
        return mi
