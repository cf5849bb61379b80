"""The one error hierarchy of fmulink.

Every error a user can cause (a bad file, a malformed scenario, a model that fails while it runs)
is a :class:`FmulinkError`; the CLI prints its message as one line and exits with status 2.
Anything else escaping is a bug in fmulink and keeps its traceback.

Messages name what failed and where: the file, the key or variable, the simulation time.

    FmulinkError
    +-- BuildError        a plant FMU or compiled kernel could not be built
    +-- FmuError          an FMU file is unusable
    +-- ScenarioError     a scenario or override is malformed or does not fit its FMUs
    +-- SimulationError   a model failed while running
    +-- RecordingError    the run folder cannot be written (not writable, full, in use by another run)
    +-- LinkError         a MAVLink link failed (LinkClosed: the peer closed it)
    +-- Interrupted       the user stopped the run
    +-- EstimatorError    an estimator got unusable input
"""

from __future__ import annotations


class FmulinkError(Exception):
    """Base class: a failure the user can act on, with a one-line message."""

    kind = "error"


class BuildError(FmulinkError):
    """A plant FMU could not be built from its C sources (no compiler, compile failure)."""

    kind = "build"


class FmuError(FmulinkError):
    """An FMU file is unusable: missing, not a zip, no modelDescription.xml, no binary, wrong interface."""

    kind = "fmu"


class ScenarioError(FmulinkError):
    """A scenario (or a command-line override) is malformed or does not fit the FMUs it names."""

    kind = "scenario"


class SimulationError(FmulinkError):
    """A model failed while running (an FMI call returned Error/Discard/Fatal, a non-finite value)."""

    kind = "simulation"

    def __init__(self, message: str, time_s: float | None = None):
        super().__init__(message)
        self.time_s = time_s


class RecordingError(FmulinkError):
    """The run folder or a file in it cannot be written: not writable, the disk (or the file size
    limit) is full, or another run is writing the same folder."""

    kind = "recording"


class LinkError(FmulinkError):
    """A link could not be opened or failed (bad URL, port in use, peer unreachable, peer silent)."""

    kind = "link"


class LinkClosed(LinkError):
    """The peer closed the link."""


class Interrupted(FmulinkError):
    """The user stopped the run (Ctrl-C / SIGTERM); the CLI exits with status 130."""

    kind = "interrupted"


class EstimatorError(FmulinkError):
    """An estimator got unusable input (wrong shapes, a covariance that is not positive definite,
    a non-finite measurement or model output); the message names the filter and the step."""

    kind = "estimator"
