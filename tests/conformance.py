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
