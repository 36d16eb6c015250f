"""The exception tree of mavstealth.

Every error a user can cause derives from :class:`MavstealthError`; input errors also derive
from :class:`ValueError` so that ``except ValueError`` keeps working.
"""

from __future__ import annotations


class MavstealthError(Exception):
    """Base class of every error raised on purpose by mavstealth."""


class FieldError(MavstealthError, ValueError):
    """A field of an input file or option is wrong: ``source: path = value: allowed``.

    Parameters
    ----------
    path : str
        Field path, e.g. ``radars[2].bandwidth_hz``; empty for the whole file.
    value : object
        The offending value.
    allowed : str
        What is allowed, e.g. ``must be > 0``.
    source : str, optional
        The file the field came from.
    """

    def __init__(self, path: str, value: object, allowed: str, source: str | None = None):
        self.path = path
        self.value = value
        self.allowed = allowed
        self.source = source
        where = f"{source}: " if source else ""
        field = f"{path} = {value!r}: " if path else ""
        super().__init__(f"{where}{field}{allowed}")


class ScenarioError(FieldError):
    """A scenario file or field is wrong (see :class:`FieldError`)."""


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


class FleetError(FieldError):
    """A fleet file, endpoint pattern or connection string is wrong (names file, field, value)."""


class MissionTimeout(LinkError):
    """A vehicle stopped answering during a MAVLink exchange.

    ``phase`` names the exchange (``heartbeat``, ``upload``, ``download``, a command),
    ``waiting_for`` the message that never came, ``tries`` how often it was asked for.
    ``all_items_sent`` is True when an upload timed out only waiting for the final MISSION_ACK.
    """

    def __init__(self, vehicle: str, phase: str, waiting_for: str, tries: int, elapsed_s: float,
                 all_items_sent: bool = False):
        self.vehicle = vehicle
        self.phase = phase
        self.waiting_for = waiting_for
        self.tries = tries
        self.elapsed_s = elapsed_s
        self.all_items_sent = all_items_sent
        super().__init__(f"{vehicle}: {phase} timed out waiting for {waiting_for} "
                         f"({tries} tries over {elapsed_s:.1f} s)")


class MissionRejected(LinkError):
    """The vehicle answered with a MISSION_ACK error (MAV_MISSION_RESULT ``code``)."""

    def __init__(self, vehicle: str, phase: str, code: int, code_name: str, explanation: str):
        self.vehicle = vehicle
        self.phase = phase
        self.code = code
        self.code_name = code_name
        self.explanation = explanation
        super().__init__(f"{vehicle}: {phase} rejected with MISSION_ACK {code_name} ({code}): {explanation}")


class MissionMismatch(LinkError):
    """The mission read back from a vehicle differs from the one uploaded."""

    def __init__(self, vehicle: str, mismatches: list[str]):
        self.vehicle = vehicle
        self.mismatches = list(mismatches)
        shown = "; ".join(self.mismatches[:3]) + (" ..." if len(self.mismatches) > 3 else "")
        super().__init__(f"{vehicle}: read-back differs in {len(self.mismatches)} place(s): {shown}")


class RunLogError(MavstealthError):
    """A run log (MCAP) cannot be read at all: names the file and what is wrong with it."""


class PlanFileError(MavstealthError, ValueError):
    """A plan file (``plan.json``) cannot be read: names the file and what is wrong."""
