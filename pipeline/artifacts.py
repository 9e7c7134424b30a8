"""Artifact kinds: how a named stage output is encoded on disk, and atomic file writes.

A stage returns plain Python objects (a dict, numpy arrays, an image array, bytes); the
runner picks the codec of the declared kind, encodes the object to bytes, and writes them
atomically. Every codec is deterministic (same object -> same bytes), so content hashes
of artifacts can serve as cache keys downstream.

Kinds (name: object <-> file):
- ``json``: dict of JSON values (numpy scalars/arrays become numbers/lists) <-> ``.json``
- ``npz``: dict of str -> numpy array (no object arrays, no pickles) <-> ``.npz``
- ``png``: uint8 (H, W) / (H, W, 3) / (H, W, 4) or uint16 (H, W) array <-> ``.png``;
  reading returns what is stored (a palette PNG gives its indices, which is what label maps
  want)
- ``image_rgb``: any image file PIL reads (PNG, JPEG, ...) -> (H, W, 3) uint8 RGB; written as
  PNG. Meant for photographs given as item inputs.
- ``text``: str <-> UTF-8 ``.txt``
- ``bytes``: bytes <-> ``.bin``
- ``mesh_obj`` / ``glb``: raw bytes (or str for OBJ) that the stage serialised itself.

There is deliberately no ``pt`` kind: torch pickles execute code on load and tie artifacts
to torch versions; use ``npz``.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import secrets
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "KINDS",
    "ArtifactError",
    "ArtifactKind",
    "atomic_write_bytes",
    "get_kind",
    "read_artifact",
    "register_kind",
    "sha256_bytes",
    "sha256_file",
    "write_artifact",
]


class ArtifactError(RuntimeError):
    """An artifact file is missing, unreadable or corrupt; the message names the path."""


@dataclass(frozen=True)
class ArtifactKind:
    """A codec: ``encode(obj) -> bytes`` and ``decode(bytes) -> obj`` plus the file extension."""

    name: str
    ext: str
    encode: Callable[[Any], bytes]
    decode: Callable[[bytes], Any]
    description: str = ""


# ---------------------------------------------------------------------------------------------
# Codecs. Encoders raise TypeError/ValueError saying what they expected and what came; the
# runner adds the stage and output names.


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"json artifact: cannot encode value of type {type(obj).__name__}")


def _encode_json(obj: Any) -> bytes:
    if not isinstance(obj, Mapping):
        raise TypeError(f"json artifact expects a dict, got {type(obj).__name__}")
    # sort_keys: the same dict always gives the same bytes, hence the same content hash.
    text = json.dumps(dict(obj), indent=2, sort_keys=True, default=_json_default)
    return (text + "\n").encode("utf-8")


def _decode_json(data: bytes) -> Any:
    return json.loads(data.decode("utf-8"))


# A fixed timestamp for zip entries: np.savez stamps the current time, so two saves of the same
# arrays would differ byte-wise and break content-hash caching downstream.
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def _encode_npz(obj: Any) -> bytes:
    if not isinstance(obj, Mapping):
        raise TypeError(f"npz artifact expects a dict of numpy arrays, got {type(obj).__name__}")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for key in sorted(obj):
            if not isinstance(key, str) or not key:
                raise TypeError(f"npz artifact keys must be non-empty str, got {key!r}")
            array = np.asarray(obj[key])
            if array.dtype.hasobject:
                raise TypeError(f"npz artifact: array {key!r} has dtype object (would need pickle)")
            with zf.open(zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_EPOCH), "w",
                         force_zip64=True) as entry:
                np.lib.format.write_array(entry, array, allow_pickle=False)
    return buf.getvalue()


def _decode_npz(data: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        return {key: npz[key] for key in npz.files}


def _encode_png(obj: Any) -> bytes:
    from PIL import Image  # PIL is only needed by image kinds

    array = np.asarray(obj)
    ok_uint8 = array.dtype == np.uint8 and (
        array.ndim == 2 or (array.ndim == 3 and array.shape[2] in (3, 4)))
    ok_uint16 = array.dtype == np.uint16 and array.ndim == 2
    if not (ok_uint8 or ok_uint16):
        raise TypeError(
            "png artifact expects uint8 (H, W), (H, W, 3), (H, W, 4) or uint16 (H, W); "
            f"got {array.dtype} {tuple(array.shape)}")
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(array)).save(buf, format="PNG")
    return buf.getvalue()


def _decode_png(data: bytes) -> np.ndarray:
    from PIL import Image

    with Image.open(io.BytesIO(data)) as image:
        return np.array(image)


def _decode_image_rgb(data: bytes) -> np.ndarray:
    from PIL import Image

    with Image.open(io.BytesIO(data)) as image:
        return np.array(image.convert("RGB"))


def _encode_text(obj: Any) -> bytes:
    if not isinstance(obj, str):
        raise TypeError(f"text artifact expects a str, got {type(obj).__name__}")
    return obj.encode("utf-8")


def _encode_bytes(obj: Any) -> bytes:
    if not isinstance(obj, bytes | bytearray | memoryview):
        raise TypeError(f"bytes artifact expects bytes, got {type(obj).__name__}")
    return bytes(obj)


def _encode_text_or_bytes(obj: Any) -> bytes:
    return obj.encode("utf-8") if isinstance(obj, str) else _encode_bytes(obj)


KINDS: dict[str, ArtifactKind] = {}


def register_kind(kind: ArtifactKind) -> None:
    """Add a kind (a stage package may define its own); names must be unique."""
    if kind.name in KINDS:
        raise ValueError(f"artifact kind {kind.name!r} is already registered")
    KINDS[kind.name] = kind


for _kind in (
    ArtifactKind("json", "json", _encode_json, _decode_json, "dict of JSON values"),
    ArtifactKind("npz", "npz", _encode_npz, _decode_npz, "dict of numpy arrays"),
    ArtifactKind("png", "png", _encode_png, _decode_png, "uint8/uint16 image array"),
    ArtifactKind("image_rgb", "png", _encode_png, _decode_image_rgb, "(H, W, 3) uint8 RGB"),
    ArtifactKind("text", "txt", _encode_text, lambda data: data.decode("utf-8"), "str"),
    ArtifactKind("bytes", "bin", _encode_bytes, bytes, "raw bytes"),
    ArtifactKind("mesh_obj", "obj", _encode_text_or_bytes, bytes, "Wavefront OBJ bytes"),
    ArtifactKind("glb", "glb", _encode_bytes, bytes, "binary glTF bytes"),
):
    register_kind(_kind)


def get_kind(name: str) -> ArtifactKind:
    """The registered kind called ``name``; the error lists the known kinds."""
    try:
        return KINDS[name]
    except KeyError:
        raise ValueError(f"unknown artifact kind {name!r}; known kinds: {sorted(KINDS)}") from None


# ---------------------------------------------------------------------------------------------
# Files.


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's content; ArtifactError naming the path if it cannot be read."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    except OSError as exc:
        raise ArtifactError(f"cannot read {path}: {exc.strerror or exc}") from exc
    return digest.hexdigest()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that ``path`` holds either its old content or all of it.

    The bytes go to ``NAME.tmp-<random>`` in the same folder (same filesystem, so the rename
    is atomic), are fsync'ed, then renamed over ``path``. A crash or SIGKILL at any point
    leaves at worst a stray ``*.tmp-*`` file, never a truncated file under the final name.
    (The folder itself is not fsync'ed: that only matters for power loss, not for the process
    crashes this guards against.)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp-{secrets.token_hex(4)}")
    # O_EXCL: never clobber another writer's temp file; 0o666 lets the umask decide, unlike
    # tempfile.mkstemp which would leave every artifact readable by its owner only.
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_artifact(path: Path, kind: str, obj: Any) -> str:
    """Encode ``obj`` with codec ``kind``, write it atomically to ``path``; return its sha256."""
    data = get_kind(kind).encode(obj)
    atomic_write_bytes(path, data)
    return sha256_bytes(data)


def read_artifact(path: Path, kind: str) -> Any:
    """Read and decode the artifact at ``path``; ArtifactError naming the path on failure."""
    codec = get_kind(kind)
    path = Path(path)
    if not path.is_file():
        raise ArtifactError(f"{kind} artifact {path} is missing")
    try:
        data = path.read_bytes()
        return codec.decode(data)
    except Exception as exc:
        raise ArtifactError(
            f"cannot read {kind} artifact {path} (corrupt or wrong kind?): "
            f"{type(exc).__name__}: {exc}") from exc
