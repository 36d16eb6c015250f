"""The exception tree of mavstealth.

Every error a user can cause derives from :class:`MavstealthError`; input errors also derive
from :class:`ValueError` so that ``except ValueError`` keeps working.
"""

from __future__ import annotations


class MavstealthError(Exception):
    """Base class of every error raised on purpose by mavstealth."""


class ScenarioError(MavstealthError, ValueError):
    """A scenario file or field is wrong.

    Parameters
    ----------
    path : str
        Field path inside the scenario, e.g. ``radars[2].bandwidth_hz``; empty for the file.
    value : object
        The offending value.
    allowed : str
        What is allowed, e.g. ``must be > 0``.
    source : str, optional
        The file the scenario came from.
    """

    def __init__(self, path: str, value: object, allowed: str, source: str | None = None):
        self.path = path
        self.value = value
        self.allowed = allowed
        self.source = source
        where = f"{source}: " if source else ""
        field = f"{path} = {value!r}: " if path else ""
        super().__init__(f"{where}{field}{allowed}")


class SynthesisError(MavstealthError, ValueError):
    """Formation synthesis got an impossible request (e.g. the box cannot hold the swarm)."""


class PlanningError(MavstealthError):
    """The planner cannot produce a path (e.g. the goal is unreachable)."""


class MissionError(MavstealthError):
    """Mission generation or encoding failed (separation, precision budget, bad files)."""


class MissionFileError(MissionError, ValueError):
    """A mission file cannot be read: names the file, and the line or field where possible."""


class LinkError(MavstealthError):
    """A MAVLink exchange failed: timeout, refusal or a mismatched peer."""
