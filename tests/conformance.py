"""Comparing an fmulink run with ``fmpy.simulate_fmu`` value by value (the conformance tests' yardstick)."""

from __future__ import annotations

import numpy as np


def element_names(name: str, shape) -> list[str]:
    """fmulink's columns for an array variable (cosim.plant.Plant.columns_of)."""
    if not shape:
        return [name]
    return [name + "".join(f"[{k + 1}]" for k in idx) for idx in np.ndindex(*shape)]


def differences(ours: np.ndarray, ref: np.ndarray, rtol: float, atol: float) -> list[str]:
    """Every way `ours` (fmulink's results.csv read by fmpy.util.read_csv) differs from FMPy's result:
    the variables recorded, the number of samples, the time grid, and each value (within rtol/atol,
    which cover only rounding: FMPy's float time grid against fmulink's integer-nanosecond one)."""
    problems = []
    ref_cols = {}
    for name in ref.dtype.names:
        shape = ref.dtype[name].shape
        for i, col in enumerate(element_names(name, shape)):
            ref_cols[col] = ref[name].reshape(len(ref), -1)[:, i].astype(np.float64) if shape else \
                ref[name].astype(np.float64)
    if set(ours.dtype.names) != set(ref_cols):
        problems.append(f"columns differ: only fmulink {sorted(set(ours.dtype.names) - set(ref_cols))}, "
                        f"only FMPy {sorted(set(ref_cols) - set(ours.dtype.names))}")
    if len(ours) != len(ref):
        problems.append(f"{len(ours)} samples against FMPy's {len(ref)}")
        return problems
    for col, want in ref_cols.items():
        if col not in ours.dtype.names:
            continue
        got = ours[col].astype(np.float64)
        bad = ~np.isclose(got, want, rtol=rtol, atol=atol)
        if bad.any():
            i = int(np.argmax(bad))
            problems.append(f"{col}: {int(bad.sum())} values differ, first at t = {ref['time'][i]}: {got[i]!r} "
                            f"against {want[i]!r}")
    return problems


def on_grid(ref: np.ndarray, times: np.ndarray) -> np.ndarray:
    """FMPy's rows at fmulink's output times: FMPy with ``record_events`` (its default) also records
    each event, before and after it; at an output time that is also an event time, the last row there
    (after the event) is the one fmulink's grid holds."""
    at = np.searchsorted(ref["time"], times + 1e-12 * (1 + np.abs(times)), side="right") - 1
    bad = (at < 0) | ~np.isclose(ref["time"][np.maximum(at, 0)], times, rtol=1e-12, atol=1e-12)
    assert not bad.any(), f"FMPy has no row at t = {times[np.argmax(bad)]}"
    # and fmulink has every output time FMPy has up to its last (events aside): the same grid (where a
    # run ends, FMPy's last row may be the event that asked to terminate, which neither records as a sample)
    k = (ref["time"] - times[0]) / (times[1] - times[0])
    on = np.isclose(k, np.round(k), rtol=0, atol=1e-6) & (k < len(times) - 0.5)
    assert len(np.unique(np.round(k[on]))) == len(times), \
        f"FMPy has {len(np.unique(np.round(k[on])))} output times, fmulink {len(times)}"
    return ref[at]
