"""The start gate: MISSION_START only once every vehicle's motors may run (sans-IO).

ArduCopter holds its motors for ``ARMING_DELAY_SEC`` after arming (2 s: a compile-time constant
in ``ArduCopter/config.h``; the 4.8 build here has no such parameter and answers PARAM_ERROR to
its name). A vehicle started before its own delay has passed takes off that much later than the
others: issue 19 saw 2.1 s (about 30 m at cruise) when one vehicle's ARM came 15 ms before
MISSION_START. The gate therefore sends MISSION_START only when every vehicle has been armed
for at least its arming delay plus :data:`START_GUARD_S`, each measured on the vehicle's own
clock (``time_boot_ms``), not the host's:

* ``armed_boot_ms``: the vehicle clock of the first time-stamped message the vehicle sent after
  it accepted the ARM (the link is ordered, so that message left after the arming: an upper
  bound of the arming instant, hence a lower bound of the time armed);
* ``now_boot_ms``: the vehicle clock of its latest time-stamped message (a lower bound of now).

A vehicle whose heartbeat after the arming says disarmed (ArduCopter disarms after
``DISARM_DELAY`` on the ground) is armed again, and its wait starts over, so the whole fleet
waits again. :func:`gate_verdict` decides from :class:`ArmState` per vehicle; the backends do
the I/O (:mod:`.pymavlink_backend`, :mod:`.mavsdk_backend`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

ARMING_DELAY_PARAM = "ARMING_DELAY_SEC"
ARDUCOPTER_ARMING_DELAY_S = 2.0  # ArduCopter/config.h ARMING_DELAY_SEC, when no parameter says otherwise
START_GUARD_S = 0.5  # beyond each vehicle's arming delay: clock reading and link latency with margin
BOOT_MS_WRAP = 1 << 32  # time_boot_ms is a uint32 (wraps after 49.7 days)


def arming_delay_s(value: float | None, ardupilot: bool) -> tuple[float, str]:
    """The arming delay to wait for and how it was found.

    ``value``: the vehicle's ``ARMING_DELAY_SEC`` if it answered one. Without it an ArduPilot
    vehicle gets ArduCopter's built-in 2 s, any other (PX4, which spools up at once after
    arming) 0 s; the text says which.
    """
    if value is not None:
        if not 0.0 <= value <= 60.0:
            raise ValueError(f"{ARMING_DELAY_PARAM} = {value:g}: must be in [0, 60] s")
        return float(value), f"{ARMING_DELAY_PARAM} = {value:g} s (read from the vehicle)"
    if ardupilot:
        return ARDUCOPTER_ARMING_DELAY_S, (f"no {ARMING_DELAY_PARAM} parameter: ArduCopter's built-in arming "
                                           f"delay of {ARDUCOPTER_ARMING_DELAY_S:g} s assumed")
    return 0.0, f"no {ARMING_DELAY_PARAM} parameter (not ArduPilot): no arming delay assumed"


def boot_ms_since(later_ms: int, earlier_ms: int) -> int:
    """``later_ms - earlier_ms`` of two ``time_boot_ms`` readings, across the uint32 wrap."""
    return (int(later_ms) - int(earlier_ms)) % BOOT_MS_WRAP


@dataclass(frozen=True)
class ArmState:
    """One vehicle at the gate.

    Parameters
    ----------
    arming_delay_s : float
        The vehicle's arming delay (:func:`arming_delay_s`).
    armed_boot_ms : int or None
        Its clock just after it accepted the ARM; None while no time-stamped message came since.
    now_boot_ms : int or None
        Its clock in its latest time-stamped message.
    disarmed : bool
        A heartbeat received after the accepted ARM says it is not armed.
    """

    arming_delay_s: float
    armed_boot_ms: int | None
    now_boot_ms: int | None
    disarmed: bool = False

    @property
    def armed_for_s(self) -> float | None:
        """How long it has been armed, on its own clock (a lower bound); None: not known yet."""
        if self.armed_boot_ms is None or self.now_boot_ms is None or self.disarmed:
            return None
        return boot_ms_since(self.now_boot_ms, self.armed_boot_ms) * 1e-3


class GateAction(enum.Enum):
    START = "start"  # every vehicle armed long enough: send MISSION_START to all now
    WAIT = "wait"
    REARM = "rearm"  # some vehicles disarmed themselves: arm them again, then everyone waits again


@dataclass(frozen=True)
class GateVerdict:
    action: GateAction
    rearm: tuple[int, ...] = ()  # indices of the vehicles to arm again
    wait_s: float | None = None  # the longest remaining wait on a vehicle clock (None: a clock unknown)


def gate_verdict(states, guard_s: float = START_GUARD_S) -> GateVerdict:
    """What the fleet does next: REARM the disarmed, START when each vehicle ``k`` has been
    armed for ``states[k].arming_delay_s + guard_s`` or longer on its own clock, else WAIT."""
    if not guard_s >= 0:
        raise ValueError(f"guard_s = {guard_s}: must be >= 0")
    states = list(states)
    if not states:
        raise ValueError("no vehicles at the start gate")
    rearm = tuple(k for k, s in enumerate(states) if s.disarmed)
    if rearm:
        return GateVerdict(GateAction.REARM, rearm)
    remaining = []
    for s in states:
        armed = s.armed_for_s
        remaining.append(None if armed is None else s.arming_delay_s + guard_s - armed)
    if any(r is None for r in remaining):
        return GateVerdict(GateAction.WAIT, wait_s=None)
    worst = max(remaining)
    return GateVerdict(GateAction.START if worst <= 0 else GateAction.WAIT, wait_s=max(0.0, worst))
