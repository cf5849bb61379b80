"""Scenario files as fmulink runs them: the co-simulation core's tables (:mod:`cosim.scenario`) with
the sections of the layers above: ``[estimator]`` (:mod:`estimators.registry`), ``[vehicle]``
(:mod:`bridge.vehicle.spec`), ``[physics]`` (:mod:`bridge.physics.spec`), ``[firmware]``
(:mod:`bridge.firmware.autopilot`), ``[stack]`` (:mod:`bridge.stack.spec`) and ``[fleet]`` (:mod:`bridge.fleet.spec`),
parsed in that order.
"""

from __future__ import annotations

from pathlib import Path

from base.errors import ScenarioError
from cosim import scenario as core
from cosim.scenario import Scenario, builtin_path
from estimators import registry

from bridge.firmware import spec as firmware
from bridge.fleet import spec as fleet_spec
from bridge.stack import spec as stack_spec
from bridge.vehicle import spec as vehicle_spec
from bridge.physics import spec as physics_spec

__all__ = ["SECTIONS", "Scenario", "as_recorded", "builtin_path", "default", "load", "parse"]
SECTIONS = (registry.SECTION, vehicle_spec.SECTION, physics_spec.SECTION, firmware.SECTION, stack_spec.SECTION,
            fleet_spec.SECTION)


def _checked(s: Scenario) -> Scenario:
    transport = s.simulation.transport
    if s.section("firmware") is not None and s.section("stack") is None:
        raise ScenarioError(f"{s.source}: firmware: a firmware flight needs a [stack] table (its mission)")
    stack = s.section("stack")
    if stack is not None and stack.controller == "formation" and s.section("fleet") is None:
        raise ScenarioError(f"{s.source}: stack.controller: 'formation' flies a fleet: add a [fleet] table")
    if s.section("fleet") is not None and transport == "direct" and s.section("firmware") is None:
        raise ScenarioError(f"{s.source}: fleet: a fleet flies over MAVLink: set simulation.transport (udp, tcp, "
                            "inproc, loopback)")
    if transport != "direct" and s.section("stack") is None:
        raise ScenarioError(f"{s.source}: simulation.transport: {transport!r} needs a [vehicle] and a [stack] table")
    return s


def parse(raw: dict, source: str, base_dir: Path, name: str) -> Scenario:
    """A scenario from parsed TOML (see :func:`cosim.scenario.parse`), every section included."""
    return _checked(core.parse(raw, source, base_dir, name, SECTIONS))


def load(path: str | Path) -> Scenario:
    """Read a scenario file (or a shipped scenario by name) with every section."""
    return _checked(core.load(path, SECTIONS))


def default() -> Scenario:
    """The embedded default scenario (``scenarios/default.toml``)."""
    return _checked(core.default(SECTIONS))


def as_recorded(s: Scenario) -> Scenario:
    """The scenario as its run recorded it, for checking a finished run folder: a fleet's plant once per
    vehicle (its columns, its tracks); any other scenario as it is."""
    return fleet_spec.expand(s) if s.section("fleet") is not None else s
