"""Doubles as text, byte for byte Python's ``repr``, formatted in C (``cosim/native/floats.c``).

``repr`` of a float is the shortest decimal that reads back as the same double, so a file of such
text reads back exactly (results.csv; ArduPilot's JSON state). The C formatter finds those digits
with Ryu and hands only infinities and NaN to CPython's own ``PyOS_double_to_string``: ~0.05 us a
value instead of ~0.5 us for ``repr`` in Python. Without a C compiler both classes format in
Python, with the same text.

- :class:`CsvText`: rows of samples as the CSV lines :class:`cosim.observers.CsvRecorder` writes.
- :class:`Template`: fixed text with doubles between its pieces (a JSON message).
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from base.clock import NS_PER_S
from base.errors import BuildError

SOURCE = Path(__file__).parent / "native" / "floats.c"
_LIB: list = []
PY_FLOAT_REPR = (ctypes.cast(ctypes.pythonapi.PyOS_double_to_string, ctypes.c_void_p).value,
                  ctypes.cast(ctypes.pythonapi.PyMem_Free, ctypes.c_void_p).value)


def library():
    """floats.c, built on first use (None when there is no C compiler); loaded with the GIL kept, since
    it calls PyOS_double_to_string."""
    if not _LIB:
        from fmus.build import shared_library

        try:
            lib = ctypes.PyDLL(str(shared_library(SOURCE)))
        except BuildError:
            lib = None
        else:
            p, i64 = ctypes.c_void_p, ctypes.c_int64
            lib.fmulink_csv_rows.restype = lib.fmulink_fill.restype = i64
            lib.fmulink_csv_rows.argtypes = [p, p, i64, i64, p, i64, p, p]
            lib.fmulink_fill.argtypes = [p, i64, p, p, p, i64, p, p]
        _LIB.append(lib)
    return _LIB[0]


class CsvText:
    """Rows of samples as CSV text, byte for byte ``repr(t / 1e9)`` and ``repr(value)`` joined by commas,
    in one C call per block; in Python when the library cannot be built or a time is past 2**53 ns
    (~104 days: the C side divides the time as a double)."""

    def __init__(self, rows: int, columns: int):
        self.cap = rows * (columns + 1) * 26 + 1
        self._out = ctypes.create_string_buffer(self.cap)
        lib = library()
        self._fn = lib.fmulink_csv_rows if lib is not None else None

    def rows(self, times_ns: np.ndarray, values: np.ndarray) -> bytes | memoryview:
        n = len(times_ns)
        if self._fn is not None and n and abs(int(times_ns[-1])) < 2**53 and abs(int(times_ns[0])) < 2**53:
            need = n * (values.shape[1] + 1) * 26 + 1
            if need > self.cap:
                self.cap, self._out = need, ctypes.create_string_buffer(need)
            times_ns = np.ascontiguousarray(times_ns, dtype=np.int64)
            values = np.ascontiguousarray(values, dtype=np.float64)
            size = self._fn(times_ns.ctypes.data, values.ctypes.data, n, values.shape[1], self._out, self.cap,
                            *PY_FLOAT_REPR)
            if size >= 0:
                return memoryview(self._out)[:size]
        return "".join(repr(t / NS_PER_S) + ("," + ",".join(map(repr, row)) if row else "") + "\n"
                       for t, row in zip(times_ns.tolist(), values.tolist())).encode()


class Template:
    """``pieces[0] + repr(x[0]) + pieces[1] + ... + repr(x[n-1]) + pieces[n]`` for the n doubles written
    into :attr:`values` (a float64 array) before each :meth:`fill`."""

    def __init__(self, pieces: Sequence[str]):
        self.pieces = [p.encode() for p in pieces]
        self.values = np.zeros(len(pieces) - 1)
        self.cap = sum(map(len, self.pieces)) + 32 * len(self.values)
        self._out = ctypes.create_string_buffer(self.cap)
        lib = library()
        self._fn = lib.fmulink_fill if lib is not None else None
        self._keep = [ctypes.create_string_buffer(p, len(p)) for p in self.pieces]
        self.ptrs = (ctypes.c_void_p * len(self.pieces))(*(ctypes.addressof(b) for b in self._keep))
        self.lens = (ctypes.c_int64 * len(self.pieces))(*map(len, self.pieces))
        self._args = (self.values.ctypes.data, len(self.values), self.ptrs, self.lens, self._out, self.cap,
                      *PY_FLOAT_REPR)

    def fill(self) -> bytes | None:
        """The text of the current :attr:`values`; None when one of them is not finite."""
        if self._fn is not None:
            n = self._fn(*self._args)
            if n >= 0:
                return ctypes.string_at(self._out, n)
            if n == -2:
                return None
        values = self.values.tolist()
        if not all(map(math.isfinite, values)):
            return None
        return b"".join(p + repr(v).encode() for p, v in zip(self.pieces, values)) + self.pieces[-1]
