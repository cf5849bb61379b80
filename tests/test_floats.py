"""cosim.floats: doubles as text in C (Ryu's shortest digits), byte for byte
Python's repr: the rows of results.csv and ArduPilot's JSON state."""

from __future__ import annotations

import re

import numpy as np

from cosim import floats
from cosim.floats import CsvText, Template

S = 1_000_000_000


def test_csv_text_is_python_repr_byte_for_byte():
    rng = np.random.default_rng(5)
    values = np.concatenate([rng.normal(size=(60, 3)) * 10.0 ** rng.integers(-320, 300, size=(60, 3)),
                             [[np.nan, np.inf, -np.inf], [0.0, -0.0, 5e-324], [1e16, 123456789.0, 0.1]]])
    times = np.cumsum(rng.integers(1, 10**9, size=len(values))).astype(np.int64)
    text = bytes(CsvText(8, 3).rows(times, values))  # more rows than its buffer was made for: it grows
    ref = "".join(repr(int(t) / S) + "," + ",".join(map(repr, row)) + "\n"
                  for t, row in zip(times.tolist(), values.tolist()))
    assert text == ref.encode()
    assert bytes(CsvText(4, 0).rows(times[:3], np.zeros((3, 0)))) == "".join(
        repr(int(t) / S) + "\n" for t in times[:3].tolist()).encode()


def hard_doubles(rng) -> np.ndarray:
    """Doubles where a shortest-digits formatter goes wrong if it can: every bit pattern at random,
    powers of 2 and of 10 and their neighbours (the asymmetric rounding intervals), subnormals, large
    integers, short decimals."""
    p2 = np.ldexp(1.0, np.arange(-1074, 1024))
    p10 = np.array([float(f"1e{k}") for k in range(-323, 309)])
    around = [x for p in (p2, p10) for x in (p, np.nextafter(p, np.inf), np.nextafter(p, 0))]
    return np.concatenate([rng.integers(0, 2**64, size=300_000, dtype=np.uint64).view(np.float64), *around,
                           rng.integers(1, 2**52, size=20_000, dtype=np.uint64).view(np.float64),
                           rng.integers(-10**17, 10**17, size=50_000).astype(np.float64),
                           np.round(rng.uniform(-1e3, 1e3, 50_000), 3), rng.normal(size=50_000)])


def test_csv_text_shortest_digits_on_hard_doubles():
    """floats.c's own shortest digits (Ryu) against repr."""
    x = hard_doubles(np.random.default_rng(11))
    x = x[:len(x) // 4 * 4].reshape(-1, 4)
    times = np.arange(len(x), dtype=np.int64) * 1_000_003
    text = bytes(CsvText(len(x), 4).rows(times, x)).decode().splitlines()
    want = [repr(int(t) / S) + "," + ",".join(map(repr, row)) for t, row in zip(times.tolist(), x.tolist())]
    bad = [(w, g) for w, g in zip(want, text) if w != g]
    assert len(text) == len(want) and not bad, bad[:5]


def test_csv_text_repeats_the_text_of_a_value_held_from_the_row_above():
    """A column holding its value (a sensor between samples) is copied from the row above: still repr, also
    for NaN, infinities, and 0.0 against -0.0 (equal, not the same bits)."""
    rng = np.random.default_rng(9)
    held = np.repeat(rng.normal(size=(40, 1)), 5, axis=0)[:, 0]
    cols = [held, np.full(200, np.nan), np.tile([0.0, -0.0], 100), np.full(200, -np.inf), rng.normal(size=200),
            np.repeat(hard_doubles(rng)[:50], 4), np.full(200, 1e-300)]
    x = np.stack(cols, axis=1)
    times = np.arange(len(x), dtype=np.int64) * 4_000_000
    text = bytes(CsvText(64, x.shape[1]).rows(times, x))
    assert text == "".join(repr(int(t) / S) + "," + ",".join(map(repr, row)) + "\n"
                           for t, row in zip(times.tolist(), x.tolist())).encode()


def test_ryu_tables():
    """floats.c's tables of 5^-i and 5^i (125 bits), regenerated from exact integers."""
    src = floats.SOURCE.read_text()

    def table(name):
        body = src[src.index(f"{name}["):].split("};")[0]
        return [lo + (hi << 64) for lo, hi in ((int(a, 16), int(b, 16)) for a, b in
                                                re.findall(r"\{0x([0-9a-f]{16})u, 0x([0-9a-f]{16})u\}", body))]

    assert table("POW5_INV_SPLIT") == [(1 << (5**i).bit_length() - 1 + 125) // 5**i + 1 for i in range(342)]
    assert table("POW5_SPLIT") == [5**i >> (5**i).bit_length() - 125 if (5**i).bit_length() >= 125
                                   else 5**i << 125 - (5**i).bit_length() for i in range(326)]


def test_template_fills_doubles_between_its_pieces():
    t = Template(['{"t":', ',"v":[', ',', ']}'])
    rng = np.random.default_rng(3)
    for x in hard_doubles(rng)[::997].reshape(-1, 3)[:2000]:
        t.values[:] = x
        if np.isfinite(x).all():
            assert t.fill() == ('{"t":%r,"v":[%r,%r]}' % tuple(x.tolist())).encode()
        else:
            assert t.fill() is None  # not JSON: the caller says which value
    t.values[:] = [1.0, -0.0, 1e-300]
    assert t.fill() == b'{"t":1.0,"v":[-0.0,1e-300]}'


def test_python_fallback_writes_the_same_text(monkeypatch):
    """Without the C library (no compiler) both classes format in Python, the same bytes."""
    x = hard_doubles(np.random.default_rng(4))[::50][:3000].reshape(-1, 3)
    times = np.arange(len(x), dtype=np.int64) * 7_000_001
    t = Template(["a", "b", "c", "d"])
    t.values[:] = [0.1, 2.5e-7, 3e20]
    compiled = bytes(CsvText(len(x), 3).rows(times, x)), t.fill()
    monkeypatch.setattr(floats, "_LIB", [None])
    t = Template(["a", "b", "c", "d"])
    t.values[:] = [0.1, 2.5e-7, 3e20]
    assert (bytes(CsvText(len(x), 3).rows(times, x)), t.fill()) == compiled
    assert compiled[1] == b"a0.1b2.5e-07c3e+20d"
