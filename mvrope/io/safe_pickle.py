"""A restricted unpickler: what the NOCS pickle format needs, and nothing that can run code.

A pickle names the callables that rebuild its objects; ``pickle.load`` imports and calls any of
them (``os.system`` included). :class:`NocsUnpickler` resolves only numpy's array, dtype and
scalar reconstructors and plain builtin containers; any other name is refused before anything is
called. Pickles written by the project and by the NOCS authors' code (Python 2 or 3, numpy 1 or 2
module paths) load unchanged.
"""

from __future__ import annotations

import io
import pickle

ALLOWED_GLOBALS: frozenset[tuple[str, str]] = frozenset({
    *((module, name) for module in ("numpy.core.multiarray", "numpy._core.multiarray")
      for name in ("_reconstruct", "scalar")),
    *((module, "_frombuffer") for module in ("numpy.core.numeric", "numpy._core.numeric")),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    *(("builtins", name) for name in ("dict", "list", "tuple", "set", "frozenset", "complex", "bytearray",
                                      "int", "float", "bool", "str", "bytes")),
    ("collections", "OrderedDict"),
    ("_codecs", "encode"),  # protocols 0-2 write bytes (an array's buffer) as encode(str, "latin1")
})
"""(module, name) pairs a pickle may name; Python 2 names are mapped to these first (fix_imports)."""


class RefusedPickleError(pickle.UnpicklingError):
    """The pickle names a global outside :data:`ALLOWED_GLOBALS`."""

    def __init__(self, module: str, name: str):
        self.module, self.name = module, name
        super().__init__(f"refused to load {module}.{name} (only numpy arrays, dtypes, scalars and builtin "
                         f"containers are allowed)")


class NocsUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) not in ALLOWED_GLOBALS:
            raise RefusedPickleError(module, name)
        return super().find_class(module, name)


def safe_load(file, encoding: str = "latin1"):
    """Unpickle from a binary file object through :class:`NocsUnpickler` (latin1 reads numpy
    arrays pickled by Python 2)."""
    return NocsUnpickler(file, encoding=encoding).load()


def safe_loads(data: bytes, encoding: str = "latin1"):
    return safe_load(io.BytesIO(data), encoding)
