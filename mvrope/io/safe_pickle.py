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
import pickletools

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


def check_memo_indices(data: bytes) -> None:
    """Refuse a memo index beyond the opcodes before it: a pickler numbers its memo entries in
    order, and the C unpickler grows its memo array to the index given, so 9 crafted bytes
    (LONG_BINPUT 795631973) would cost it gigabytes and seconds before any other check."""
    try:
        for count, (opcode, arg, pos) in enumerate(pickletools.genops(data)):
            if opcode.name in _PUT_OPCODES and int(arg) > count:
                raise pickle.UnpicklingError(f"memo index {arg} at byte {pos} is beyond the {count} opcodes before it")
    except (ValueError, TypeError) as exc:  # an unknown opcode or a truncated argument
        raise pickle.UnpicklingError(" ".join(str(exc).split())) from None


_PUT_OPCODES = frozenset({"PUT", "BINPUT", "LONG_BINPUT"})


def safe_loads(data: bytes, encoding: str = "latin1"):
    """Unpickle ``data`` through :class:`NocsUnpickler` (latin1 reads numpy arrays pickled by
    Python 2), after :func:`check_memo_indices`."""
    check_memo_indices(data)
    return NocsUnpickler(io.BytesIO(data), encoding=encoding).load()


def safe_load(file, encoding: str = "latin1"):
    """:func:`safe_loads` of a binary file object's whole content (read first: a crafted length
    field then cannot make a buffered reader allocate it)."""
    return safe_loads(file.read(), encoding)
