"""Read and write a vehicle's parameters by name: PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE (sans-IO).

The same shape as the mission transfers of :mod:`mavstealth.mavlink.protocol` (``start``,
``handle``, ``poll``, ``finished``, ``deadline_s``, ``error``), driven by
:meth:`mavstealth.mavlink.link.VehicleChannel.run`:

* :class:`ParamRead` asks for every name at once and again for the ones still missing after
  each timeout; it ends when all arrived or the retries are spent, with :attr:`ParamRead.values`
  and :attr:`ParamRead.missing` (a vehicle stays silent about a name it does not have, so a
  missing name is not an error here: the caller decides);
* :class:`ParamSet` sends PARAM_SET for every name and waits for the PARAM_VALUE each one
  answers (the value the vehicle now holds); names without an answer after the retries are
  a :class:`~mavstealth.model.errors.MissionTimeout`.

A vehicle that answers PARAM_ERROR (ArduPilot 4.7+: the name does not exist) settles that name
at once: it is in ``missing`` and in ``refused`` (name -> ``MAV_PARAM_ERROR`` code) and is not
asked again, so a read of an absent name costs no timeout.

Values are float32 on the wire (``MAV_PARAM_TYPE_REAL32``); :func:`same_value` compares a
read-back with what was meant at that resolution.
"""

from __future__ import annotations

from typing import Mapping

from mavstealth.mavlink.protocol import Ids, mavlink
from mavstealth.model.errors import MissionTimeout

MAV_PARAM_TYPE_REAL32 = 9


def same_value(sent: float, read: float) -> bool:
    """True when ``read`` is ``sent`` at float32 resolution."""
    return abs(float(read) - float(sent)) <= 1e-6 * max(1.0, abs(float(sent)))


def _param_id(msg) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.rstrip("\x00")


class _ParamExchange:
    phase = "parameters"

    def __init__(self, ids: Ids, vehicle: str, names, timeout_s: float, retries: int):
        self.ids = ids
        self.vehicle = vehicle
        self.names = tuple(dict.fromkeys(names))
        for n in self.names:
            if not 1 <= len(n) <= 16:
                raise ValueError(f"parameter name {n!r}: 1 to 16 characters")
        self.timeout_s = timeout_s
        self.max_retries = retries
        self.values: dict[str, float] = {}
        self.types: dict[str, int] = {}
        self.refused: dict[str, int] = {}  # PARAM_ERROR (MAVLink 2.1, ArduPilot 4.7+): name -> MAV_PARAM_ERROR
        self.done = False
        self.error: Exception | None = None
        self.deadline_s: float | None = None
        self.retries = 0
        self.ignored = 0
        self._started_s = 0.0

    @property
    def finished(self) -> bool:
        return self.done or self.error is not None

    @property
    def missing(self) -> tuple[str, ...]:
        return tuple(n for n in self.names if n not in self.values)

    @property
    def _unsettled(self) -> tuple[str, ...]:
        """Names neither answered nor refused by PARAM_ERROR: the ones worth asking again."""
        return tuple(n for n in self.names if n not in self.values and n not in self.refused)

    @property
    def progress(self) -> tuple[int, int]:
        return len(self.values), len(self.names)

    def _requests(self, names) -> list:
        """The frames that ask for ``names``: the hook :class:`ParamRead` and :class:`ParamSet` define."""
        raise NotImplementedError(f"{type(self).__name__} defines no parameter requests")

    def start(self, now_s: float) -> list:
        self._started_s = now_s
        if not self.names:
            self.done = True
            return []
        self.deadline_s = now_s + self.timeout_s
        return self._requests(self.names)

    def _accept(self, msg, name: str) -> bool:
        return True

    def handle(self, msg, now_s: float) -> list:
        kind = msg.get_type()
        if self.finished or kind not in ("PARAM_VALUE", "PARAM_ERROR"):
            return []
        if msg.get_srcSystem() != self.ids.target_system:
            self.ignored += 1
            return []
        name = _param_id(msg)
        if name not in self.names:
            return []
        if kind == "PARAM_ERROR":
            if getattr(msg, "target_system", 0) not in (0, self.ids.own_system):
                self.ignored += 1
                return []
            self.refused[name] = int(msg.error)
        elif not self._accept(msg, name):
            return []
        else:
            self.values[name] = float(msg.param_value)
            self.types[name] = int(msg.param_type)
        if not self._unsettled:
            self.done = True
            self.deadline_s = None
        else:
            self.deadline_s = now_s + self.timeout_s
        return []

    def _give_up(self, now_s: float) -> None:
        self.done = True

    def poll(self, now_s: float) -> list:
        if self.finished or self.deadline_s is None or now_s < self.deadline_s:
            return []
        if self.retries >= self.max_retries:
            self.deadline_s = None
            self._give_up(now_s)
            return []
        self.retries += 1
        self.deadline_s = now_s + self.timeout_s
        return self._requests(self._unsettled)


class ParamRead(_ParamExchange):
    """PARAM_REQUEST_READ of ``names``; ends with :attr:`values` and :attr:`missing`."""

    phase = "parameter read"

    def _requests(self, names) -> list:
        return [mavlink.MAVLink_param_request_read_message(self.ids.target_system, self.ids.target_component,
                                                           n.encode("ascii"), -1) for n in names]


class ParamSet(_ParamExchange):
    """PARAM_SET of ``values`` (name -> value, REAL32); ends when every name was answered.

    :attr:`values` then holds what the vehicle answered (it may clamp a value to its range).
    """

    phase = "parameter set"

    def __init__(self, ids: Ids, vehicle: str, values: Mapping[str, float], timeout_s: float = 1.5,
                 retries: int = 5):
        super().__init__(ids, vehicle, tuple(values), timeout_s, retries)
        self.sent = {k: float(v) for k, v in values.items()}

    def _requests(self, names) -> list:
        return [mavlink.MAVLink_param_set_message(self.ids.target_system, self.ids.target_component,
                                                  n.encode("ascii"), self.sent[n], MAV_PARAM_TYPE_REAL32)
                for n in names]

    def _give_up(self, now_s: float) -> None:
        self.error = MissionTimeout(self.vehicle, "PARAM_SET", f"PARAM_VALUE for {', '.join(self.missing)}",
                                    self.retries, now_s - self._started_s)
