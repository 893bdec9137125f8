"""Hypothesis strategies that damage a valid file: byte-level edits (flip, truncate, insert,
delete, duplicate, swap a token for an awkward one) and structured edits of a parsed document
(a JSON, TOML or YAML value replaced, deleted or added anywhere in the tree; an array of another
shape or dtype in a pickle; an image of another size, dtype or channel count in a PNG)."""

from __future__ import annotations

import re

import cv2
import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

AWKWARD_TOKENS = [b"", b"0", b"-0", b"1", b"-1", b"3", b"6", b"7", b"255", b"256", b"65535", b"65536", b"1e308",
                  b"-1e308", b"1e400", b"1e-320", b"nan", b"NaN", b"inf", b"-inf", b"Infinity", b"1.5", b"0x10",
                  b"99999999999999999999999", b"x", b"\xff\xfe", b"\x00", b"\n", b",", b" ", b"#", b"[", b"]",
                  b"{", b"}", b'"', b":", b"=", b"- ", b"true", b"null", b"~", b"&a", b"*a", b"!!python/object:os.system",
                  b"1" * 400, b"[" * 200,
                  b"1" * 5000, b"[" * 5000, b"{" * 5000]
"""Tokens that reach the corners of number parsing, encodings and the formats' syntax."""

_TOKEN = re.compile(rb"[^\s,\[\]{}:=\"]+")


@st.composite
def mutated_bytes(draw, original: bytes, max_edits: int = 4) -> bytes:
    """``original`` with 1..max_edits byte-level edits."""
    data = bytearray(original)
    for _ in range(draw(st.integers(1, max_edits))):
        kind = draw(st.sampled_from(["flip", "truncate", "insert", "delete", "duplicate", "token", "byte"]))
        n = len(data)
        if kind == "flip" and n:
            i = draw(st.integers(0, n - 1))
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif kind == "byte" and n:
            data[draw(st.integers(0, n - 1))] = draw(st.integers(0, 255))
        elif kind == "truncate":
            del data[draw(st.integers(0, n)):]
        elif kind == "insert":
            i = draw(st.integers(0, n))
            data[i:i] = draw(st.one_of(st.sampled_from(AWKWARD_TOKENS), st.binary(max_size=16)))
        elif kind == "delete" and n:
            i = draw(st.integers(0, n - 1))
            del data[i:i + draw(st.integers(1, 16))]
        elif kind == "duplicate" and n:
            i = draw(st.integers(0, n - 1))
            j = min(n, i + draw(st.integers(1, 64)))
            data[j:j] = data[i:j]
        elif kind == "token":
            tokens = list(_TOKEN.finditer(bytes(data)))
            if tokens:
                m = draw(st.sampled_from(tokens))
                data[m.start():m.end()] = draw(st.sampled_from(AWKWARD_TOKENS))
    return bytes(data)


def text_line_edits(original: bytes) -> st.SearchStrategy[bytes]:
    """Line-level edits of a text file: a line dropped, repeated, moved or replaced by awkward text."""
    lines = original.split(b"\n")

    @st.composite
    def edit(draw):
        out = list(lines)
        for _ in range(draw(st.integers(1, 3))):
            if not out:
                break
            i = draw(st.integers(0, len(out) - 1))
            kind = draw(st.sampled_from(["drop", "repeat", "swap", "replace"]))
            if kind == "drop":
                del out[i]
            elif kind == "repeat":
                out.insert(i, out[i])
            elif kind == "swap":
                j = draw(st.integers(0, len(out) - 1))
                out[i], out[j] = out[j], out[i]
            else:
                out[i] = b" ".join(draw(st.lists(st.sampled_from(AWKWARD_TOKENS), max_size=10)))
        return b"\n".join(out)

    return edit()


def damaged_text(original: bytes) -> st.SearchStrategy[bytes]:
    return st.one_of(mutated_bytes(original), text_line_edits(original))


# ---------------------------------------------------------------------------------------------
# Structured documents

finite_or_not_floats = st.floats(allow_nan=True, allow_infinity=True)
JSON_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-(2 ** 70), 2 ** 70), finite_or_not_floats,
                         st.text(max_size=8), st.sampled_from([0, 1, -1, 255, 1000, 0.5, 1e308, 10 ** 400, "", "x"]))
json_values = st.recursive(JSON_SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=6), st.dictionaries(st.text(max_size=6), inner, max_size=4)), max_leaves=12)
"""Any JSON value, NaN and infinities included (Python's json writes and reads them)."""

TOML_SCALARS = st.one_of(st.booleans(), st.integers(-(2 ** 63), 2 ** 63 - 1), finite_or_not_floats,
                         st.text(max_size=8), st.dates(), st.datetimes(), st.times(),
                         st.sampled_from([0, 1, -1, 2, 16, 8192, 100000, 0.0, 1e9, "", "mug", "+z", "orbit"]))
toml_values = st.recursive(TOML_SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=6), inner, max_size=4)), max_leaves=10)
"""Any value a TOML document can hold (tomllib gives dates and times too)."""


def _paths(doc, prefix=()):
    """Every path (tuple of keys / indices) into a nested dict/list document, the root included."""
    yield prefix
    if isinstance(doc, dict):
        for key, value in doc.items():
            yield from _paths(value, prefix + (key,))
    elif isinstance(doc, list):
        for i, value in enumerate(doc):
            yield from _paths(value, prefix + (i,))


def _copy(doc):
    if isinstance(doc, dict):
        return {k: _copy(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_copy(v) for v in doc]
    return doc


@st.composite
def mutated_document(draw, doc, values: st.SearchStrategy = json_values, key_names=(), max_edits: int = 3):
    """``doc`` (nested dicts and lists) with 1..max_edits edits: a value replaced by ``values``,
    deleted, or a key added (drawn from ``key_names`` or any text)."""
    doc = _copy(doc)
    for _ in range(draw(st.integers(1, max_edits))):
        path = draw(st.sampled_from(list(_paths(doc))))
        kind = draw(st.sampled_from(["replace", "delete", "add"]))
        if not path:
            if kind == "replace":
                doc = draw(values)
            continue
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        if kind == "replace":
            parent[path[-1]] = draw(values)
        elif kind == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.one_of(st.sampled_from(list(key_names) or [""]), st.text(max_size=6)))] = draw(values)
        else:
            parent.insert(path[-1], draw(values))
    return doc


# ---------------------------------------------------------------------------------------------
# Arrays and images

ARRAY_DTYPES = st.sampled_from([np.float64, np.float32, np.float16, np.int64, np.int32, np.uint8, np.int8,
                                np.bool_, np.complex128, "U3", "S2"])


def arrays() -> st.SearchStrategy[np.ndarray]:
    """numpy arrays of 0..4 dimensions, any small shape, many dtypes, awkward values included."""
    return ARRAY_DTYPES.flatmap(lambda dtype: hnp.arrays(dtype, hnp.array_shapes(min_dims=0, max_dims=4,
                                                                                    min_side=0, max_side=5)))


pickle_values = st.one_of(arrays(), json_values, st.tuples(json_values, json_values),
                          st.lists(arrays(), max_size=3), st.binary(max_size=8), st.complex_numbers())
"""What a foreign pickle may hold under a key: arrays of any shape and dtype, containers, scalars."""


def images(height: int, width: int) -> st.SearchStrategy[np.ndarray]:
    """Images a PNG can hold: the right size or a nearby one, grey/RGB/RGBA, 8 or 16 bit."""
    sizes = st.one_of(st.just((height, width)), st.tuples(st.integers(1, height + 3), st.integers(1, width + 3)))
    channels = st.sampled_from([None, 3, 4])
    dtypes = st.sampled_from([np.uint8, np.uint16])

    def build(args):
        (h, w), c, dtype = args
        shape = (h, w) if c is None else (h, w, c)
        return hnp.arrays(dtype, shape, elements=st.integers(0, np.iinfo(dtype).max))

    return st.tuples(sizes, channels, dtypes).flatmap(build)


def png_bytes(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    assert ok
    return buf.tobytes()
