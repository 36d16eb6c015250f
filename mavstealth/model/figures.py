"""The named Pd figures of a plan, printed alike by ``plan``, ``run``, ``missions``, ``check`` and ``review``
(``review`` from the run log's ``/plan/summary`` ``figures``, the same record).

One plan, one set of figures (issue 21): each is named by what it is, so that a headline
cannot be read as another (``plan`` printed "max Pd 0.1037", the planner's formations, where
``run`` printed 0.0553, the formations as flown):

* ``ideal``: the held cells' largest Pd with the formations flown perfectly;
* ``expected``: the same under the total positioning error (tolerance and waypoint encoding);
* ``held max as encoded``: the held segments with the decoded waypoints (``changes.held_max_pd``,
  at least the cells' own figure);
* ``flight max``: the held cells and the formation changes between them together, in the Pd
  kind the plan was planned with (``plan.json`` ``changes.flight_max_pd``);
* ``cumulative``: ``1 - prod (1 - P)`` over the held cells and the changes (the held cells alone
  when no change was priced), in the same kind;
* ``baseline``: the baseline plan's largest Pd on its own path (the incoherent swarm), and the
  incoherent swarm on this plan's path.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

from mavstealth.model.plan import PdKind, Plan, PlanMode


@dataclass(frozen=True)
class NamedFigures:
    """A plan's named figures (nan: not recorded in the plan)."""

    mode: str
    planned_with: str
    as_flown: bool  # the formations were chosen by the schedule (plan.schedule)
    ideal_max_pd: float
    expected_max_pd: float
    flight_max_pd: float
    cumulative_pd: float
    cumulative_with_changes: bool
    changes: int
    baseline_max_pd: float  # the baseline plan's own path
    incoherent_max_pd: float  # the incoherent swarm on this path
    held_encoded_max_pd: float = math.nan  # the held segments as the waypoints encode them (changes.held_max_pd)


    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (nan: null)."""
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "NamedFigures":
        """Inverse of :meth:`to_dict` (a record missing a field raises ``KeyError``)."""
        out = {}
        for f in fields(cls):
            v = d.get(f.name) if f.name == "held_encoded_max_pd" else d[f.name]  # (added later: absent is nan)
            out[f.name] = math.nan if v is None else v
        return cls(**out)


def _field(x: Any, key: str, default: Any = math.nan) -> Any:
    """``x.key`` or ``x[key]`` (metrics are a :class:`PlanMetrics` or, in older callers, a plain mapping)."""
    if x is None:
        return default
    if hasattr(x, key):  # PlanMetrics, PathPd, ModeSummary (PlanMetrics is also a Mapping of its JSON keys)
        return getattr(x, key)
    if isinstance(x, Mapping):
        return x.get(key, default)
    return default


def named_figures(plan: Plan) -> NamedFigures:
    """The figures of ``plan`` as its file records them (see the module docstring)."""
    m = plan.metrics
    cells = plan.cells
    if plan.mode is PlanMode.BASELINE:
        kind = PdKind.BASELINE
    else:
        kind = PdKind(str(_field(m, "planned_with", PdKind.IDEAL)))
        kind = PdKind.IDEAL if kind is PdKind.BASELINE else kind
    pd = _field(m, "pd", None) or {}

    def held(k: PdKind) -> float:
        if str(k) in pd:
            return float(_field(pd[str(k)], "max_pd"))
        return max(c.pd_stealth_expected if k is PdKind.EXPECTED else c.pd_baseline if k is PdKind.BASELINE
                   else c.pd_stealth for c in cells)

    ch = plan.changes
    own = held(kind)
    flight = float(ch.flight_max_pd) if ch is not None else math.nan
    if ch is not None:
        cumulative, with_changes = float(ch.cumulative_pd), True
    else:
        cumulative, with_changes = float(_field(m, "cumulative_pd")), False
    if plan.mode is PlanMode.BASELINE:
        baseline = own
    else:
        other = _field(m, "other", None)
        if other is None and isinstance(m, Mapping):  # a plain plan.json mapping
            other = m.get("baseline_summary")
        baseline = float(_field(other, "max_pd"))
    n_changes = sum(1 for c in ch.changes if c.from_cell >= 0 and c.to_cell >= 0) if ch is not None else 0
    return NamedFigures(mode=str(plan.mode), planned_with=str(kind), as_flown=plan.schedule is not None,
                        ideal_max_pd=held(PdKind.IDEAL), expected_max_pd=held(PdKind.EXPECTED),
                        flight_max_pd=flight, cumulative_pd=cumulative, cumulative_with_changes=with_changes,
                        changes=n_changes, baseline_max_pd=baseline, incoherent_max_pd=held(PdKind.BASELINE),
                        held_encoded_max_pd=float(ch.held_max_pd) if ch is not None else math.nan)


def _pd(x: float) -> str:
    return "not priced" if math.isnan(x) else f"{x:.4g}"


def figures_text(plan: Plan | NamedFigures) -> str:
    """One line naming every figure (the same words in every command)."""
    f = plan if isinstance(plan, NamedFigures) else named_figures(plan)
    which = ("as flown (formations chosen by the schedule)" if f.as_flown else "the planner's formations")
    head = f"Pd of the {f.mode} plan, {which}, planned with the {f.planned_with} RCS: "
    parts = [f"ideal max {_pd(f.ideal_max_pd)} (held cells)", f"expected max {_pd(f.expected_max_pd)} (held cells)"]
    if f.mode == "baseline":
        parts = [f"baseline max {_pd(f.incoherent_max_pd)} (incoherent swarm, held cells)"]
    if f.mode != "baseline" and not math.isnan(f.held_encoded_max_pd):
        parts.append(f"held max as encoded {_pd(f.held_encoded_max_pd)} (the decoded waypoints, {f.planned_with})")
    parts.append(f"flight max {_pd(f.flight_max_pd)} (held cells and {f.changes} changes, {f.planned_with})"
                 if not math.isnan(f.flight_max_pd) else "flight max not priced (no missions built)")
    parts.append(f"cumulative {_pd(f.cumulative_pd)} ("
                 f"{'held cells and changes' if f.cumulative_with_changes else 'held cells only'}, {f.planned_with})")
    if f.mode != "baseline":
        parts.append(f"baseline max {_pd(f.baseline_max_pd)} (the baseline plan's own path; the incoherent swarm on "
                     f"this path {_pd(f.incoherent_max_pd)})")
    return head + "; ".join(parts)


def fallback_text(plan: Plan) -> str:
    """Where and why the plan's cells are costed as the incoherent swarm (issue 21: formations that
    hurt); "" when every cell is costed as its formation."""
    cells = [(k, c) for k, c in enumerate(plan.cells) if c.fallback]
    if not cells:
        return ""
    lines = [f"formations that hurt: {len(cells)} of {len(plan.cells)} cells costed as the incoherent swarm (as the "
             "baseline is), where every formation of the map is seen more; they keep their formation, priced as "
             "flown by the missions:"]
    lines += [f"  cell {k} ({c.ix}, {c.iy}): {c.fallback}" for k, c in cells]
    return "\n".join(lines)
