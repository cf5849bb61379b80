"""The plant FMUs that ship with fmulink, built from C sources on first use.

``fmus.path("uav")`` returns the path of a built, cached ``uav.fmu`` (compiling it if needed);
``fmus.PLANTS`` names the plants: ``stochastic`` (paper A eq. 1-2), ``uav`` (paper A eq. 29) and
``two_link`` (paper B eq. 26-33). How the sources become an FMU is described in ``fmus.build``.

May import: base (and FMPy's headers, the machine's C compiler).
"""

from __future__ import annotations

from pathlib import Path

from . import build

PLANTS: tuple[str, ...] = build.plant_names()


def path(name: str, interfaces: tuple[str, ...] | None = None, fmi_version: str = "2.0") -> Path:
    """The built .fmu of plant NAME (see :func:`fmus.build.build`)."""
    return build.build(name, interfaces, fmi_version)


__all__ = ["PLANTS", "path", "build"]
