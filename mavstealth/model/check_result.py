"""What a check finds: the violation and per-cell records, and when an achieved Pd exceeds the plan.

The result types of a check (:mod:`sim.core.checks` runs it on the sim's flight, ``check --flown``
on a flown log) that ``check.json``, the ``check`` command, the run log and the review all read:
the simulator feeds them, the log and the review read them without depending on the simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# A planned Pd is "exceeded" when the achieved one is this much above it (absolute) and this
# factor above it (relative): Pd values of 1e-6 against 2e-6 are not an anomaly.
PD_EXCESS_ABS = 0.01
PD_EXCESS_REL = 2.0


def pd_exceeds(achieved: float, planned: float) -> bool:
    """Whether an achieved Pd exceeds the planned one (:data:`PD_EXCESS_ABS`, :data:`PD_EXCESS_REL`)."""
    return achieved > planned + PD_EXCESS_ABS and achieved > PD_EXCESS_REL * planned


@dataclass(frozen=True)
class Violation:
    """One stretch of a UAV outside the tolerance, a separation breach, or a cell without a window.

    The one violation record of a check: ``check.json``, the ``check`` command and the run log
    (``/sim/violations``) all read it.

    Parameters
    ----------
    kind : str
        ``"formation"`` (a UAV above the tolerance), ``"separation"`` (two UAVs closer than the
        required separation) or ``"window"`` (no common held window in a cell).
    cell : int
        Plan cell index; -1 for a separation breach (it may happen outside every cell).
    uavs : tuple of int
        UAV indices (0-based): ``(i,)`` for formation, the pair ``(i, j)``, ``i < j``, for
        separation, ``()`` for a window.
    t_start_s, t_end_s, t_max_s : float
        The stretch and the time of its worst step, s from the start.
    size_m : float
        Worst formation error or smallest distance, m (``inf`` for a window).
    limit_m : float
        The tolerance (formation, window) or the required separation, m.
    detail : str
    """

    kind: str
    cell: int
    uavs: tuple[int, ...]
    t_start_s: float
    t_end_s: float
    t_max_s: float
    size_m: float
    limit_m: float
    detail: str = ""

    @property
    def uav(self) -> int:
        """The (first) UAV involved, -1 for none."""
        return self.uavs[0] if self.uavs else -1

    def to_dict(self) -> dict[str, object]:
        """The ``check.json`` entry (format version 1)."""
        return {"kind": self.kind, "cell": self.cell, "uav": self.uav, "t_start_s": self.t_start_s,
                "t_end_s": self.t_end_s, "t_max_s": self.t_max_s, "size_m": self.size_m, "detail": self.detail}


@dataclass(frozen=True)
class CellStealth:
    """The stealth achieved in one cell's held window (NaN where the window never opened)."""

    pd_ideal_track_max: float = float("nan")  # the planned formation on the flown track
    pd_achieved_max: float = float("nan")
    pd_achieved_mean: float = float("nan")
    rel_incoherent_db_max: float = float("nan")  # worst |AF|^2/N over radars and samples, flown


@dataclass(frozen=True)
class CellCheck:
    """Planned against achieved in one plan cell, built once the flight is over.

    The one per-cell record of a check: ``check.json``, the ``check`` command and the run log
    (``/sim/cells``) all read it. Errors in metres, times in seconds from the start of the run;
    ``max_error_m`` and ``rms_error_m`` per UAV, empty when the window never opened.
    """

    cell: int
    ix: int
    iy: int
    t_open_s: float | None = None
    t_close_s: float | None = None
    planned_duration_s: float = 0.0
    entry_spread_s: float = 0.0
    max_error_m: tuple[float, ...] = ()
    rms_error_m: tuple[float, ...] = ()
    steps: int = 0
    violation_steps: int = 0
    settle_s: float = 0.0  # from the window's opening to its last step above the tolerance
    min_separation_m: float = math.inf
    pd_planned: float = float("nan")
    pd_planned_expected: float = float("nan")
    pd_baseline: float = float("nan")
    pd_ideal_track_max: float = float("nan")
    pd_achieved_max: float = float("nan")
    pd_achieved_mean: float = float("nan")
    rel_incoherent_db_max: float = float("nan")  # worst |AF|^2/N over radars and samples, flown

    @property
    def max_m(self) -> float:
        return max(self.max_error_m) if self.max_error_m else float("nan")

    @property
    def rms_m(self) -> float:
        return float(np.sqrt(np.mean(np.square(self.rms_error_m)))) if self.rms_error_m else float("nan")
