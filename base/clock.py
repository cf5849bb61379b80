"""Simulation time as an integer count of nanoseconds.

Every communication point is ``start + k * step`` computed in integers, never accumulated in floating
point, so recorded samples are exactly evenly spaced and a multi-rate plant that steps every N base
steps meets the others exactly. FMUs receive ``t_ns / 1e9`` (the correctly rounded double).
"""

from __future__ import annotations

import math
import numbers
import time
from decimal import Decimal, InvalidOperation

from .errors import ScenarioError

NS_PER_S = 1_000_000_000


def to_ns(seconds: numbers.Real, what: str) -> int:
    """Seconds (as written by a user: ``0.001`` means exactly one million ns) to integer nanoseconds.

    The decimal value of the float's shortest representation is used, so ``0.1`` is exactly
    100_000_000 ns. Values finer than 1 ns are rounded to the nearest nanosecond.
    """
    if isinstance(seconds, bool) or not isinstance(seconds, numbers.Real):
        raise ScenarioError(f"{what}: expected a number of seconds, got {seconds!r}")
    if not math.isfinite(seconds):
        raise ScenarioError(f"{what}: must be finite, got {seconds!r}")
    try:  # any real number (numpy's scalars, as FMPy computes defaults, included) by its float's repr
        value = int(seconds) if isinstance(seconds, numbers.Integral) else float(seconds)
        return int((Decimal(repr(value)) * NS_PER_S).to_integral_value())
    except InvalidOperation:
        raise ScenarioError(f"{what}: not a time: {seconds!r}") from None


def to_s(t_ns: int) -> float:
    """Integer nanoseconds to seconds (correctly rounded)."""
    return t_ns / NS_PER_S


def sped_up(speed: float):
    """A monotonic clock [s] that runs ``speed`` times as fast as the wall clock, from now on (a real-time
    vehicle's ``[vehicle] speed``, as PX4 SITL's PX4_SIM_SPEED_FACTOR)."""
    if speed == 1.0:
        return time.monotonic
    t0 = time.monotonic()
    return lambda: t0 + (time.monotonic() - t0) * speed
