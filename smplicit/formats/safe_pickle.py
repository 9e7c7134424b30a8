"""Restricted unpickling for files that users bring (SMPL models, FrankMocap predictions).

``pickle.load`` on an untrusted file can run any code. This unpickler admits only numpy
arrays, dtypes and scalars, scipy sparse matrices and plain containers; chumpy objects (the
official SMPL ``.pkl`` files store arrays as chumpy ``Ch``) are read into a stand-in whose
array is recovered, so chumpy need not be installed. Anything else is refused with an error
naming the file and the class it asked for.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np

_ALLOWED = {
    ("builtins", name)
    for name in ("dict", "list", "tuple", "set", "frozenset", "slice", "complex", "object",
                 "bytearray", "int", "float", "str", "bool")
} | {
    ("collections", "OrderedDict"),
    ("_codecs", "encode"),  # protocol-2 pickles rebuild bytes with it (text -> bytes only)
    ("copy_reg", "_reconstructor"),
    ("copyreg", "_reconstructor"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
}  # fmt: skip
_SPARSE = {"csc_matrix", "csr_matrix", "coo_matrix"}


class UnsafePickleError(pickle.UnpicklingError):
    """A pickle asked for a class that is not on the allow-list."""


class ChumpyStandIn:
    """Receives the state of a chumpy object; ``array()`` returns its value."""

    def __setstate__(self, state):
        self.__dict__.update(state if isinstance(state, dict) else {"x": state})

    def array(self) -> np.ndarray:
        return np.asarray(self.__dict__.get("x"))


def _numpy_dtype_class(name: str):
    # numpy pickles dtypes of numpy >= 1.25 as e.g. numpy.dtypes.Float64DType.
    import numpy.dtypes

    cls = getattr(numpy.dtypes, name, None)
    if isinstance(cls, type) and issubclass(cls, np.dtype):
        return cls
    return None


class RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file, source: str = "<bytes>"):
        super().__init__(file, encoding="latin1")
        self.source = source

    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        if module == "numpy.dtypes" and _numpy_dtype_class(name) is not None:
            return _numpy_dtype_class(name)
        if module.startswith("scipy.sparse") and name in _SPARSE:
            return super().find_class(module, name)
        if module.split(".")[0] == "chumpy":
            return ChumpyStandIn
        raise UnsafePickleError(
            f"{self.source}: refusing to unpickle {module}.{name}: only numpy arrays, scipy "
            "sparse matrices and plain containers are allowed in this file"
        )


def _plain(value):
    """Replace chumpy stand-ins by their arrays, recursively through containers."""
    if isinstance(value, ChumpyStandIn):
        return value.array()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, tuple):
        return tuple(_plain(v) for v in value)
    return value


def load_pickle(path: str | Path):
    """Load an untrusted pickle file with the restricted unpickler.

    Raises:
        FileNotFoundError, UnsafePickleError, or ValueError naming the file when the bytes
        are not a pickle.
    """
    path = Path(path)
    data = path.read_bytes()
    try:
        return _plain(RestrictedUnpickler(io.BytesIO(data), str(path)).load())
    except UnsafePickleError:
        raise
    except Exception as exc:  # truncated or not a pickle at all
        raise ValueError(f"{path}: not a readable pickle file ({exc})") from exc
