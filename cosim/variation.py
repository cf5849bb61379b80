"""Seeded variation: scenario values drawn per seed from declared distributions.

Any value of a scenario file may be written as a distribution, an inline table with one key:

    start_values = { mass = { uniform = [1.4, 1.6] }, wind_n = { normal = [0.0, 1.5] } }
    [[events]]
    time = { uniform = [10.0, 20.0] }          # a fault time
    set = "quad.motor_eff1"
    value = { choice = [0.0, 0.5] }

``uniform = [a, b]`` (a <= b), ``normal = [mean, sd]`` (sd >= 0), ``choice = [v, ...]`` (numbers,
strings or booleans). Each value is drawn when the scenario is read, for its ``simulation.seed``
(``--seed`` and a campaign's seeds draw again): from a PCG64 generator seeded by the seed and the
CRC-32 of the value's key, so a value's draw depends on the seed and its own key only (adding a
distribution elsewhere changes no other draw). The run's summary records every value drawn
(``"drawn"``, by key) and its ``scenario.toml`` holds the values as drawn.
"""

from __future__ import annotations

import math
import zlib
from typing import Any, Mapping

import numpy as np

from base.errors import ScenarioError
from base.tables import type_name

KINDS = ("uniform", "normal", "choice")


def is_distribution(v: Any) -> bool:
    return isinstance(v, Mapping) and len(v) == 1 and next(iter(v)) in KINDS


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def draw(raw: Mapping[str, Any], source: str, seed: int | None = None) -> tuple[dict, dict[str, Any]]:
    """``raw`` with every distribution replaced by its draw for ``seed`` (default: ``simulation.seed``);
    and the draws by key. A scenario with no distribution comes back as it is."""
    found: list[str] = []
    _walk(raw, "", found)
    if not found:
        return dict(raw), {}
    sim = raw.get("simulation", {})
    if seed is None:
        seed = sim.get("seed") if isinstance(sim, Mapping) else None
    if is_distribution(seed):
        raise ScenarioError(f"{source}: simulation.seed: the seed the draws come from cannot be drawn itself")
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ScenarioError(f"{source}: {found[0]}: a drawn value needs simulation.seed (an integer) to draw from")
    drawn: dict[str, Any] = {}
    return _resolve(raw, "", source, seed, drawn), drawn


def _walk(v: Any, key: str, found: list[str]) -> None:
    if is_distribution(v):
        found.append(key)
    elif isinstance(v, Mapping):
        for k, x in v.items():
            _walk(x, f"{key}.{k}" if key else str(k), found)
    elif isinstance(v, list):
        for i, x in enumerate(v):
            _walk(x, f"{key}[{i}]", found)


def _resolve(v: Any, key: str, source: str, seed: int, drawn: dict) -> Any:
    if is_distribution(v):
        value = _draw_one(v, key, source, seed)
        drawn[key] = value
        return value
    if isinstance(v, Mapping):
        return {k: _resolve(x, f"{key}.{k}" if key else str(k), source, seed, drawn) for k, x in v.items()}
    if isinstance(v, list):
        return [_resolve(x, f"{key}[{i}]", source, seed, drawn) for i, x in enumerate(v)]
    return v


def _draw_one(d: Mapping[str, Any], key: str, source: str, seed: int):
    kind, args = next(iter(d.items()))
    where = f"{source}: {key}.{kind}"
    rng = np.random.Generator(np.random.PCG64([seed & 0xFFFFFFFFFFFFFFFF, zlib.crc32(key.encode())]))
    if kind == "choice":
        if not isinstance(args, list) or not args or not all(isinstance(a, (int, float, str, bool)) for a in args):
            raise ScenarioError(f"{where}: expected a non-empty array of numbers, strings or booleans, got "
                                f"{type_name(args)} {args!r}")
        return args[int(rng.integers(len(args)))]
    if not isinstance(args, list) or len(args) != 2 or not all(_number(a) for a in args):
        what = "[a, b]" if kind == "uniform" else "[mean, sd]"
        raise ScenarioError(f"{where}: expected {what}, two finite numbers, got {type_name(args)} {args!r}")
    a, b = float(args[0]), float(args[1])
    if kind == "uniform":
        if a > b:
            raise ScenarioError(f"{where}: [{a:g}, {b:g}] is empty: a must not be above b")
        return float(rng.uniform(a, b)) if a < b else a
    if b < 0:
        raise ScenarioError(f"{where}: the standard deviation must be >= 0, got {b:g}")
    return float(a + b * rng.standard_normal())
