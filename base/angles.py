"""Angles."""

from __future__ import annotations

import math


def wrap(a: float) -> float:
    """An angle into [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi
