"""Typed access to one TOML table of a scenario, with errors that name the file and the key.

Each layer parses its own tables with it (the co-simulation core its ``[simulation]``, ``[plants]``
and the rest; the estimators ``[estimator]``; the MAVLink bridge ``[vehicle]`` and ``[stack]``), so
every message reads ``FILE: KEY: what was wrong``.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from .clock import to_ns
from .errors import ScenarioError


class TableReader:
    """One table ``table`` at ``prefix`` of the file ``source``; keys outside ``allowed`` are errors."""

    def __init__(self, source: str, table: Mapping[str, Any], prefix: str, allowed: set[str]):
        self.source, self.table, self.prefix = source, table, prefix
        if not isinstance(table, Mapping):
            raise self.error("", f"expected a table, got {type_name(table)}")
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise self.error(unknown[0], f"unknown key (expected one of: {', '.join(sorted(allowed))})")

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix and k else (self.prefix or k)

    def error(self, k: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {self.key(k)}: {msg}")

    def get(self, k: str, types: tuple[type, ...], what: str, default=None, required=False):
        if k not in self.table:
            if required:
                raise self.error(k, f"missing (expected {what})")
            return default
        v = self.table[k]
        if isinstance(v, bool) and bool not in types:
            raise self.error(k, f"expected {what}, got a boolean")
        if not isinstance(v, types):
            raise self.error(k, f"expected {what}, got {type_name(v)} {v!r}")
        return v

    def time(self, k: str, default: int | None = None, required=False) -> int | None:
        v = self.get(k, (int, float), "a time in seconds", None, required)
        if v is None:
            return default
        if not math.isfinite(v):
            raise self.error(k, f"must be finite, got {v!r}")
        return to_ns(v, self.key(k))

    def ref(self, k: str, required=True) -> tuple[str, str]:
        return split_ref(self.get(k, (str,), '"plant.variable"', None, required), self.source, self.key(k))

    def numbers(self, k: str, what: str = "an array of numbers") -> tuple[float, ...] | None:
        """An array of numbers (not booleans) as floats; None when the key is absent."""
        if k not in self.table:
            return None
        v = self.get(k, (list,), what)
        if not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in v):
            raise self.error(k, f"expected {what}")
        return tuple(float(c) for c in v)


def split_ref(v, source: str, key: str) -> tuple[str, str]:
    """``"plant.variable"`` into its two parts."""
    if not isinstance(v, str):
        raise ScenarioError(f'{source}: {key}: expected "plant.variable", got {type_name(v)} {v!r}')
    plant, dot, var = v.partition(".")
    if not dot or not plant or not var:
        raise ScenarioError(f'{source}: {key}: expected "plant.variable", got {v!r}')
    return plant, var


def type_name(v) -> str:
    """How a TOML value's type reads in an error."""
    return {str: "a string", int: "an integer", float: "a number", bool: "a boolean", list: "an array",
            dict: "a table"}.get(type(v), type(v).__name__)
