"""A MATLAB level-5 MAT-file writer for what a run writes: float64 vectors, scalar integers, text, and
structs of them.

scipy.io.savemat wrote results.mat before, but importing scipy.io costs about 0.25 s (it pulls in
scipy.sparse and, through scipy's array-API layer, numpy.testing and numpy.f2py): more than the
simulation of a 10 s run (issue 17). This module writes the same bytes as ``savemat(...,
oned_as="column")`` with the fixed text header (tests/test_matfile.py compares them), with nothing but
numpy. Layout (MathWorks, "MAT-File Format", level 5): a 128-byte header, then per variable one
miMATRIX element: array flags, dimensions, name, data; every element padded to 8 bytes, one of at
most 4 bytes packed into its tag.
"""
from __future__ import annotations

import struct

import numpy as np

MI_INT8, MI_INT32, MI_UINT32, MI_DOUBLE, MI_INT64, MI_MATRIX, MI_UTF8 = 1, 5, 6, 9, 12, 14, 16
MX_STRUCT, MX_CHAR, MX_DOUBLE, MX_INT64 = 2, 4, 6, 14
MAX_FIELD_NAME = 31   # without savemat's long_field_names, as MATLAB before 7.6 reads them


def header(text: str) -> bytes:
    """The 128-byte file header: ``text`` (at most 116 ASCII characters, space padded), no subsystem data,
    version 0x0100, and 'IM' for this machine's byte order as MATLAB writes it."""
    raw = text.encode("ascii")
    if len(raw) > 116:
        raise ValueError("a MAT-file header text holds at most 116 characters")
    return raw.ljust(116) + bytes(8) + struct.pack("=H", 0x0100) + np.uint16(0x4D49).tobytes()


def _element(mdtype: int, data: bytes) -> bytes:
    if len(data) <= 4:   # small data element: size and type in one 32-bit word, data in the other
        return struct.pack("=I", (len(data) << 16) + mdtype) + data.ljust(4, b"\0")
    return struct.pack("=II", mdtype, len(data)) + data + bytes(-len(data) % 8)


def _matrix(mclass: int, dims: tuple[int, int], name: bytes, body: bytes) -> bytes:
    flags = struct.pack("=IIII", MI_UINT32, 8, mclass, 0)
    content = flags + _element(MI_INT32, struct.pack("=ii", *dims)) + _element(MI_INT8, name) + body
    return struct.pack("=II", MI_MATRIX, len(content)) + content


def _value(value, name: bytes) -> bytes:
    if isinstance(value, dict):
        return _struct(value, name)
    if isinstance(value, str):
        if value == "":
            return _matrix(MX_CHAR, (0, 0), name, _element(MI_UTF8, b""))
        return _matrix(MX_CHAR, (1, len(value)), name, _element(MI_UTF8, value.encode("utf-8")))
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return _matrix(MX_INT64, (1, 1), name, _element(MI_INT64, struct.pack("=q", int(value))))
    arr = np.asarray(value)
    if arr.ndim != 1 or arr.dtype != np.float64:
        raise TypeError(f"MAT-file variable {name.decode('latin-1') or 'field'}: expected a 1-D float64 array, "
                        f"got {arr.dtype} of shape {arr.shape}")
    dims = (0, 0) if arr.size == 0 else (arr.size, 1)   # a vector is a column (savemat's oned_as="column")
    return _matrix(MX_DOUBLE, dims, name, _element(MI_DOUBLE, arr.tobytes()))


def _struct(fields: dict, name: bytes) -> bytes:
    names = list(fields)
    if not names or any(not n or n[0] in "_0123456789" for n in names):
        raise ValueError(f"MAT-file struct {name.decode('latin-1')}: field names must be non-empty and start "
                         f"with a letter, got {names}")
    length = max(len(n) for n in names) + 1
    if length > MAX_FIELD_NAME + 1:
        raise ValueError(f"Field names are restricted to {MAX_FIELD_NAME} characters")
    body = _element(MI_INT32, struct.pack("=i", length))
    body += _element(MI_INT8, b"".join(n.encode("ascii").ljust(length, b"\0") for n in names))
    body += b"".join(_value(fields[n], b"") for n in names)
    return _matrix(MX_STRUCT, (1, 1), name, body)


def mat_bytes(variables: dict, text: str) -> bytes:
    """The MAT-file of ``variables`` (name -> 1-D float64 array, int, str or a dict of those) with the
    header ``text``."""
    return header(text) + b"".join(_value(v, k.encode("latin-1")) for k, v in variables.items())
