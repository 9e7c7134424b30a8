"""Artifact kinds: how a named output is encoded on disk, and atomic file writes.

The library and the pipeline (``pipeline.artifacts`` re-exports this module) write their
files through these, so that everything the project writes is atomic and deterministic.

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
- ``jpeg``: uint8 (H, W, 3) RGB array <-> ``.jpg`` at quality 85: lossy, for pictures meant
  for eyes (thumbnails), never for data; reading returns (H, W, 3) uint8 RGB
- ``image_rgb``: any image file PIL reads (PNG, JPEG, ...) -> (H, W, 3) uint8 RGB; written as
  PNG. Meant for photographs given as item inputs.
- ``text``: str <-> UTF-8 ``.txt``
- ``bytes``: bytes <-> ``.bin``
- ``mesh_obj`` / ``glb``: raw bytes (or str for OBJ) that the stage serialised itself.
- ``bundle``: dict of relative file name -> bytes <-> a *folder* ``NAME.bundle/`` holding one
  file per entry (names may contain ``/`` for subfolders). The folder is written as a whole
  (``atomic_write_folder``) and its content hash is ``bundle_sha256``, which ``sha256_file``
  also returns for a folder, so the runner caches and checks it like any file artifact.

There is deliberately no ``pt`` kind: torch pickles execute code on load and tie artifacts
to torch versions; use ``npz``.
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import io
import json
import os
import secrets
import shutil
import sys
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from glob import escape as glob_escape
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "KINDS",
    "ArtifactError",
    "ArtifactKind",
    "atomic_write_bytes",
    "atomic_write_folder",
    "bundle_sha256",
    "check_bundle_name",
    "get_kind",
    "read_artifact",
    "read_folder",
    "register_kind",
    "sha256_bytes",
    "sha256_file",
    "write_artifact",
]


class ArtifactError(RuntimeError):
    """An artifact file is missing, unreadable or corrupt; the message names the path."""


@dataclass(frozen=True)
class ArtifactKind:
    """A codec: ``encode(obj) -> bytes`` and ``decode(bytes) -> obj`` plus the file extension.

    A *folder* kind (``folder=True``) is stored as a folder ``NAME.<ext>/``: its ``encode``
    gives ``{relative file name: bytes}`` (the folder's files) and ``decode`` takes that dict.
    """

    name: str
    ext: str
    encode: Callable[[Any], Any]
    decode: Callable[[Any], Any]
    description: str = ""
    folder: bool = False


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


JPEG_QUALITY = 85  # thumbnails: a fifth of the PNG's bytes, artefacts hard to see at that size


def _encode_jpeg(obj: Any) -> bytes:
    from PIL import Image

    array = np.asarray(obj)
    if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] != 3:
        raise TypeError(f"jpeg artifact expects uint8 (H, W, 3) RGB; got {array.dtype} "
                        f"{tuple(array.shape)}")
    buf = io.BytesIO()
    # No EXIF, no timestamps, fixed settings: the same array always gives the same bytes.
    Image.fromarray(np.ascontiguousarray(array)).save(buf, format="JPEG", quality=JPEG_QUALITY)
    return buf.getvalue()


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


def check_bundle_name(name: Any) -> str:
    """ValueError unless ``name`` is a canonical relative POSIX file name: non-empty parts
    joined by ``/``, no ``.`` or ``..`` part, not absolute, no backslash or NUL."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"bundle artifact: file names must be non-empty str, got {name!r}")
    if name.startswith("/") or "\\" in name or "\0" in name:
        raise ValueError(f"bundle artifact: file name {name!r} must be relative, with '/' as "
                         "the only separator and no NUL")
    parts = name.split("/")
    if any(part in ("", ".", "..") for part in parts):
        raise ValueError(f"bundle artifact: file name {name!r} has an empty, '.' or '..' part")
    return name


def _encode_bundle(obj: Any) -> dict[str, bytes]:
    if not isinstance(obj, Mapping):
        raise TypeError(f"bundle artifact expects a dict of file name -> bytes, got "
                        f"{type(obj).__name__}")
    files: dict[str, bytes] = {}
    for name in sorted(obj, key=str):
        check_bundle_name(name)
        data = obj[name]
        if not isinstance(data, bytes | bytearray | memoryview):
            raise TypeError(f"bundle artifact: {name!r} must be bytes, got {type(data).__name__}")
        files[name] = bytes(data)
    dirs = {"/".join(n.split("/")[:k]) for n in files for k in range(1, n.count("/") + 1)}
    clash = sorted(dirs & set(files))
    if clash:
        raise ValueError(f"bundle artifact: {clash} are both files and folders of other files")
    return files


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
    ArtifactKind("jpeg", "jpg", _encode_jpeg, _decode_image_rgb, "(H, W, 3) uint8 RGB, lossy"),
    ArtifactKind("text", "txt", _encode_text, lambda data: data.decode("utf-8"), "str"),
    ArtifactKind("bytes", "bin", _encode_bytes, bytes, "raw bytes"),
    ArtifactKind("mesh_obj", "obj", _encode_text_or_bytes, bytes, "Wavefront OBJ bytes"),
    ArtifactKind("glb", "glb", _encode_bytes, bytes, "binary glTF bytes"),
    ArtifactKind("bundle", "bundle", _encode_bundle, dict, "folder: dict of file name -> bytes",
                 folder=True),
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


def bundle_sha256(file_hashes: Mapping[str, str]) -> str:
    """Content hash of a bundle from ``{relative name: hex sha256 of its bytes}``.

    sha256 over the names in sorted (code point) order of ``name UTF-8, NUL, hex digest,
    newline``: names cannot hold NUL, so the encoding is unambiguous; the empty bundle hashes
    as sha256 of nothing.
    """
    digest = hashlib.sha256()
    for name in sorted(file_hashes):
        digest.update(name.encode("utf-8") + b"\0" + file_hashes[name].encode("ascii") + b"\n")
    return digest.hexdigest()


def _folder_files(path: Path) -> list[str]:
    """Relative POSIX names of the files under folder ``path``; ArtifactError on a symlink or
    a special file (a bundle holds regular files only)."""
    names = []
    for root, dirs, files in os.walk(path, onerror=_raise_walk_error):
        for entry in (*dirs, *files):
            full = Path(root, entry)
            if full.is_symlink() or not (full.is_dir() or full.is_file()):
                raise ArtifactError(f"bundle folder {path} holds {full}, which is a symlink or "
                                    "not a regular file")
        names.extend(Path(root, f).relative_to(path).as_posix() for f in files)
    return sorted(names)


def _raise_walk_error(exc: OSError) -> None:
    raise ArtifactError(f"cannot list {exc.filename}: {exc.strerror or exc}") from exc


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's content; ArtifactError naming the path if it cannot be read.

    For a folder: its ``bundle_sha256`` (the hash a ``bundle`` artifact was recorded with).
    """
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        return bundle_sha256({name: sha256_file(path / name) for name in _folder_files(path)})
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


_PARTIAL, _OLD = "partial-", "old-"  # never ".tmp-": the runner unlinks "*.tmp-*" as files


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths in one atomic step (Linux ``renameat2(RENAME_EXCHANGE)``);
    False where the OS, libc or filesystem cannot, so the caller falls back."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):  # libc older than glibc 2.28
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                          ctypes.c_uint]
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(err, f"cannot exchange {a} and {b}: {os.strerror(err)}")


def atomic_write_folder(path: Path, files: Mapping[str, bytes]) -> None:
    """Make folder ``path`` hold exactly ``files`` ({relative name: bytes}), atomically.

    The files are written and fsync'ed in a sibling ``NAME.partial-<random>/``, which then
    takes the place of ``path``: if ``path`` exists, the two are swapped in one atomic step
    (Linux ``renameat2(RENAME_EXCHANGE)``) and the old folder is deleted. Where the OS or
    filesystem cannot swap, the old folder is first renamed to ``NAME.old-<random>``: a crash
    between the two renames leaves no ``path`` (the cache then sees the artifact as missing
    and reruns), never a half-written one. Strays of earlier crashed writes of the same
    ``path`` are deleted first. Names are checked with ``check_bundle_name``.
    """
    path = Path(path)
    files = _encode_bundle(files)
    path.parent.mkdir(parents=True, exist_ok=True)
    for prefix in (_PARTIAL, _OLD):
        for stray in path.parent.glob(f"{glob_escape(path.name)}.{prefix}*"):
            _remove(stray)
    tmp = path.with_name(f"{path.name}.{_PARTIAL}{secrets.token_hex(4)}")
    tmp.mkdir()  # fails if it exists: never share another writer's folder
    try:
        folders = {tmp}
        for name, data in files.items():
            target = tmp / name
            if target.parent not in folders:
                target.parent.mkdir(parents=True, exist_ok=True)
                folders.update((target.parent, *target.parent.parents))
            with open(target, "xb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        for folder in folders:
            if folder == tmp or tmp in folder.parents:
                _fsync(folder)  # the entries of each new folder
        if not os.path.lexists(path):
            os.rename(tmp, path)
        elif _exchange(tmp, path):
            _remove(tmp)  # now the old content
        else:
            old = path.with_name(f"{path.name}.{_OLD}{secrets.token_hex(4)}")
            os.rename(path, old)
            os.rename(tmp, path)
            _remove(old)
    except BaseException:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_folder(path: Path) -> dict[str, bytes]:
    """The files under folder ``path`` as ``{relative POSIX name: bytes}``, sorted by name."""
    path = Path(path)
    try:
        return {name: (path / name).read_bytes() for name in _folder_files(path)}
    except OSError as exc:
        raise ArtifactError(f"cannot read bundle folder {path}: {exc.strerror or exc}") from exc


def write_artifact(path: Path, kind: str, obj: Any) -> str:
    """Encode ``obj`` with codec ``kind``, write it atomically to ``path``; return its sha256
    (for a folder kind, ``bundle_sha256`` of its files)."""
    codec = get_kind(kind)
    if codec.folder:
        files = codec.encode(obj)
        atomic_write_folder(path, files)
        return bundle_sha256({name: sha256_bytes(data) for name, data in files.items()})
    data = codec.encode(obj)
    atomic_write_bytes(path, data)
    return sha256_bytes(data)


def read_artifact(path: Path, kind: str) -> Any:
    """Read and decode the artifact at ``path``; ArtifactError naming the path on failure."""
    codec = get_kind(kind)
    path = Path(path)
    if codec.folder:
        if not path.is_dir():
            raise ArtifactError(f"{kind} artifact {path} (a folder) is missing")
        return codec.decode(read_folder(path))
    if not path.is_file():
        raise ArtifactError(f"{kind} artifact {path} is missing")
    try:
        data = path.read_bytes()
        return codec.decode(data)
    except Exception as exc:
        raise ArtifactError(
            f"cannot read {kind} artifact {path} (corrupt or wrong kind?): "
            f"{type(exc).__name__}: {exc}") from exc
