"""The detection range table printed by ``plan`` and ``run`` (and the planner bench): per radar, the plain
swarm's range and the formations' as flown (:mod:`mavstealth.planning.range_report`)."""

from __future__ import annotations

from rich.table import Table


def _cell_runs(cells) -> str:
    """Cell indices as runs: ``0-7, 12``."""
    runs: list[list[int]] = []
    for k in cells:
        if runs and k == runs[-1][1] + 1:
            runs[-1][1] = k
        else:
            runs.append([k, k])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def range_table(plan, scenario, pds=(0.5,)) -> Table:
    """Per radar: the plain swarm's detection range and the formations' along ``plan`` (as flown),
    ideal and expected (:func:`mavstealth.planning.range_report.detection_ranges`)."""
    from mavstealth.planning.range_report import detection_ranges

    rows = detection_ranges(plan, scenario, pds)
    t = Table(title=f"{scenario.name}: detection range the formations take from each radar ({plan.mode}, as flown)")
    for col in ("radar", "Pd", "plain km", "formation km", "taken km", "taken %", "worst dB (cell)", "cells seen"):
        t.add_column(col, justify="left" if col in ("radar", "cells seen") else "right")
    for x in rows:
        plain = "-" if x.plain_range_m != x.plain_range_m else f"{x.plain_range_m / 1e3:.1f}"
        if not x.recorded:
            t.add_row(x.radar, f"{x.pd:g}", plain, "not recorded", "", "", "", "no per-radar figures in the plan")
        elif not x.seen:
            t.add_row(x.radar, f"{x.pd:g}", plain, plain, "0", "0", "", "none: never sees the path")
        else:
            t.add_row(x.radar, f"{x.pd:g}", plain,
                      f"{x.range_ideal_m / 1e3:.1f}/{x.range_expected_m / 1e3:.1f}",
                      f"{x.reduction_m(False) / 1e3:.1f}/{x.reduction_m(True) / 1e3:.1f}",
                      f"{100 * x.reduction_fraction(False):.1f}/{100 * x.reduction_fraction(True):.1f}",
                      f"{x.rel_db_ideal:+.1f} ({x.worst_cell_ideal})/{x.rel_db_expected:+.1f} ({x.worst_cell_expected})",
                      f"{len(x.cells)}: {_cell_runs(x.cells)}")
    t.caption = ("ideal/expected (under the total positioning error). plain: the incoherent swarm (N sigma) in the "
                 "scenario's Pd model; formation: the worst |AF|^2/N toward the radar over the path cells it sees "
                 "(peak over its padded sector), range x sigma_rel^(1/4) (radar equation: SNR ~ sigma/R^4)")
    return t
