"""Minimum 3D separation along synchronized formation changes, and how conflicts are resolved.

All UAVs fly every leg in the same time (see ``missions``), so on a leg UAV ``i`` moves as
``p_i(s) = a_i + s (b_i - a_i)`` with the same ``s`` in [0, 1] for all. The relative position
``p_i - p_j`` is then linear in ``s`` and its minimum norm has a closed form: the check below
is exact, not sampled (:func:`sampled_min_separation_m` is the fine-sampling cross-check used
in the tests). The swarm reference moves the same for everyone and cancels out, so the check
runs on the formation offsets.

As flown, identical vehicles with identical tracking loops keep this geometry while every
UAV gets the same command (a formation held through speed changes and turns). During a
formation change a real loop lags and, at the end of a move, overshoots the relative
position by about the relative velocity times the velocity time constant; missions keep the
loop linear (slow changes), end every change gently, and require ``margin_m`` extra where a
pair passes inside a move (:func:`required_expansion`). Pairs that end a move at exactly the
minimum separation (formations synthesized on the constraint) can still dip below it by the
remaining overshoot, a few millimetres.

Conflicts are resolved, in this order (:func:`plan_transition`):

1. the bottleneck assignment (smallest largest move, ``assignment.bottleneck_assignment``);
2. another assignment: the sum-of-squares (CAPT) assignment;
3. an intermediate formation: expand the current formation about the reference by a factor
   ``k``, move to the next formation expanded by ``k``, contract. Pairwise distances only
   grow while expanding and shrink back to valid ones while contracting; the middle move is
   the original move scaled by ``k``, so ``k = min_sep / closest approach`` resolves it;
4. otherwise :class:`~mavstealth.model.errors.MissionError` naming the transition and the UAVs.
"""

from __future__ import annotations

import enum
import functools
from dataclasses import dataclass

import numpy as np

from mavstealth.missions.assignment import bottleneck_assignment, min_square_assignment
from mavstealth.model.errors import MissionError
from mavstealth.physics.separation import closest_pairs

# Slack for rounding in the planned geometry: formations synthesized at exactly the minimum
# separation must pass. The int32 encoding then moves positions by ~1 cm more (reported).
SEPARATION_SLACK_M = 1e-6


class Resolution(enum.Enum):
    """How a transition was made to respect the minimum separation."""

    BOTTLENECK = "bottleneck"  # bottleneck assignment, straight synchronized moves
    MIN_SQUARES = "min-squares"  # another assignment: sum of squared moves (CAPT)
    FIXED = "fixed"  # an assignment imposed by the caller, straight synchronized moves
    EXPANDED = "expanded"  # intermediate formation: expand, move, contract


@dataclass(frozen=True)
class Closest:
    """Closest approach of one synchronized move: UAVs ``i`` < ``j`` at fraction ``s``."""

    distance_m: float
    i: int
    j: int
    s: float


@dataclass(frozen=True)
class Transition:
    """A resolved formation change.

    ``perm[i]`` is the next-formation slot row that UAV ``i`` (in current order) takes;
    ``configurations`` are the successive (N, 3) offset configurations in UAV order, first
    the current one, last the next formation permuted by ``perm``; consecutive ones are one
    synchronized leg each.
    """

    perm: np.ndarray
    configurations: tuple[np.ndarray, ...]
    resolution: Resolution
    closest: Closest
    expansion: float = 1.0


@functools.lru_cache(maxsize=16)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    iu, ju = np.triu_indices(n, 1)
    iu.setflags(write=False)
    ju.setflags(write=False)
    return iu, ju


def closest_approach(a_m: np.ndarray, b_m: np.ndarray) -> Closest:
    """Exact closest approach of synchronized straight moves ``a[i] -> b[i]``.

    Parameters
    ----------
    a_m, b_m : ndarray, shape (N, 3)
        Start and end position of each UAV, metres (same row = same UAV).

    Returns
    -------
    Closest
        Smallest pairwise distance over the move, the pair and the fraction of the move.
    """
    if np.asarray(a_m).shape[0] < 2:
        return Closest(float("inf"), 0, 0, 0.0)
    dist, s, iu, ju = pair_approaches(a_m, b_m)
    k = int(np.argmin(dist))
    return Closest(float(dist[k]), int(iu[k]), int(ju[k]), float(s[k]))


def pair_approaches(a_m: np.ndarray, b_m: np.ndarray):
    """Closest approach of every pair ``i < j``: distances, fractions ``s`` and the indices.

    ``a_m``, ``b_m`` have shape (..., N, 3) (leading axes: several moves at once); the
    results have shape (..., P) with ``P = N (N - 1) / 2``.
    """
    a = np.asarray(a_m, dtype=float)
    b = np.asarray(b_m, dtype=float)
    iu, ju = _pairs(a.shape[-2])
    r0 = a[..., iu, :] - a[..., ju, :]
    dist, s = _closest(r0, (b[..., iu, :] - b[..., ju, :]) - r0)
    return dist, s, iu, ju


def still_approaches(a_m: np.ndarray, b_m: np.ndarray, still_m: np.ndarray) -> np.ndarray:
    """Closest approach of a UAV moving straight ``a_m -> b_m`` to UAVs standing at ``still_m``
    (broadcast against each other, (..., 3)): :func:`pair_approaches` for those pairs, without
    laying them out as two-UAV moves.

    Component by component (no (..., 3) arrays: the broadcast of a few moving UAVs against many
    standing ones stays one array per axis), in the order of :func:`_closest`'s ``einsum``
    (x + z, then + y) and ``norm`` ((x + y) + z), so the figures are :func:`_closest`'s."""
    a, b, c = (np.asarray(v, dtype=float) for v in (a_m, b_m, still_m))
    r0x, r0y, r0z = (a[..., k] - c[..., k] for k in range(3))
    dx, dy, dz = ((b[..., k] - c[..., k]) - r for k, r in zip(range(3), (r0x, r0y, r0z)))
    dd = (dx * dx + dz * dz) + dy * dy
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(dd > 0, -((r0x * dx + r0z * dz) + r0y * dy) / dd, 0.0)
    s = np.clip(s, 0.0, 1.0)
    ex, ey, ez = r0x + s * dx, r0y + s * dy, r0z + s * dz
    return np.sqrt((ex * ex + ey * ey) + ez * ez)


def _closest(r0: np.ndarray, dr: np.ndarray):
    """Distance and fraction of the closest point of relative moves ``r0 -> r0 + dr`` (..., 3)."""
    dd = np.einsum("...j,...j->...", dr, dr)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(dd > 0, -np.einsum("...j,...j->...", r0, dr) / dd, 0.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(r0 + s[..., None] * dr, axis=-1), s


def required_expansion(a_m: np.ndarray, b_m: np.ndarray, min_separation_m: float, margin_m: float = 0.0):
    """Smallest factor ``k >= 1`` with every pair at least its requirement, and the worst pair.

    A pair whose closest approach lies inside the move must keep ``min_separation_m +
    margin_m`` (room for tracking errors in flight); one whose closest point is an end of the
    move (a held formation, synthesized at exactly the minimum) needs ``min_separation_m``.
    Returns ``(k, Closest)``; ``k = inf`` when a pair collides exactly.
    """
    if np.asarray(a_m).shape[0] < 2:
        return 1.0, Closest(float("inf"), 0, 0, 0.0)
    dist, s, iu, ju = pair_approaches(a_m, b_m)
    interior = (s > 1e-9) & (s < 1 - 1e-9)
    need = np.where(interior, min_separation_m + margin_m, min_separation_m - SEPARATION_SLACK_M)
    with np.errstate(divide="ignore"):
        ratio = np.where(dist > 0, need / dist, np.inf)
    k = int(np.argmax(ratio))
    return max(1.0, float(ratio[k])), Closest(float(dist[k]), int(iu[k]), int(ju[k]), float(s[k]))


def closest_approach_path(configurations) -> tuple[Closest, int]:
    """Closest approach over consecutive synchronized legs; returns it and the leg index."""
    best, leg = Closest(float("inf"), 0, 0, 0.0), 0
    for k in range(len(configurations) - 1):
        c = closest_approach(configurations[k], configurations[k + 1])
        if c.distance_m < best.distance_m:
            best, leg = c, k
    return best, leg


def sampled_min_separation_m(a_m: np.ndarray, b_m: np.ndarray, samples: int = 2001) -> float:
    """Smallest pairwise distance at ``samples`` evenly spaced fractions of the move, metres."""
    a = np.asarray(a_m, dtype=float)
    b = np.asarray(b_m, dtype=float)
    s = np.linspace(0.0, 1.0, samples)[:, None, None]
    p = a[None] + s * (b - a)[None]  # (S, N, 3)
    return float(closest_pairs(p)[0].min())


def _uav(i: int) -> str:
    return f"uav-{i + 1:02d}"


def plan_transition(
    current_m: np.ndarray,
    next_slots_m: np.ndarray,
    min_separation_m: float,
    *,
    label: str = "transition",
    max_expansion: float = 3.0,
    perm: np.ndarray | None = None,
    margin_m: float = 0.0,
) -> Transition:
    """Assign the UAVs to the next formation's slots and make the change separation-safe.

    Parameters
    ----------
    current_m : ndarray, shape (N, 3)
        Current offsets of the UAVs (row = UAV), metres.
    next_slots_m : ndarray, shape (N, 3)
        Offsets of the next formation's slots (row = slot), metres.
    min_separation_m : float
        Required 3D distance between any two UAVs at every instant, metres.
    label : str
        Names the transition in error messages (cells and their grid indices).
    max_expansion : float
        Largest expansion factor of an intermediate formation (>= 1; 1 disables it).
    perm : ndarray of int, shape (N,), optional
        A fixed assignment (e.g. landing pads for RTL): only step 3 may then change the path.
    margin_m : float
        Extra distance for pairs whose closest approach lies inside a move (not at a held
        formation): room for the tracking errors of flight (:func:`required_expansion`).

    Raises
    ------
    MissionError
        No assignment and no intermediate formation keeps the separation; names the UAVs.
    """
    a = np.asarray(current_m, dtype=float)
    b = np.asarray(next_slots_m, dtype=float)
    need = min_separation_m - SEPARATION_SLACK_M
    if len(a) > 1:
        gap, gi, gj = closest_pairs(a)
        if gap < need:
            raise MissionError(
                f"separation: {label}: {_uav(int(gi))} and {_uav(int(gj))} are already "
                f"{gap:.3f} m apart before the change (minimum {min_separation_m:g} m)"
            )
    attempts = []
    perms = {}
    if perm is not None:
        strategies = ((Resolution.FIXED, lambda a, b: np.asarray(perm, dtype=int)),)
    else:
        strategies = ((Resolution.BOTTLENECK, bottleneck_assignment), (Resolution.MIN_SQUARES, min_square_assignment))
    for resolution, assign in strategies:
        p = assign(a, b)
        perms[resolution] = p
        k, c = required_expansion(a, b[p], min_separation_m, margin_m)
        if k <= 1.0:
            return Transition(p, (a, b[p]), resolution, closest_approach(a, b[p]))

        attempts.append((resolution, c, k))
    # Intermediate formation: expand, move expanded, contract (module docstring, step 3).
    best = None
    for resolution, c, k in attempts:
        if np.isfinite(k) and (best is None or k < best[0]):
            best = (k * (1 + 1e-3), perms[resolution])
    if best is not None and best[0] <= max_expansion:
        k, p = best
        configurations = (a, k * a, k * b[p], b[p])
        # expanding and contracting only scale pair distances monotonically: their minima are
        # the valid formations at their ends; only the expanded move needs checking
        worst, c = required_expansion(k * a, k * b[p], min_separation_m, margin_m)
        if worst <= 1.0:
            sep_a, sep_b = float(closest_pairs(a)[0]), float(closest_pairs(b)[0])
            ends = min(sep_a, sep_b) if len(a) > 1 else float("inf")
            if ends < c.distance_m:
                c = closest_approach(a, a) if sep_a <= sep_b else closest_approach(b[p], b[p])
            return Transition(p, configurations, Resolution.EXPANDED, c, expansion=k)
    text = "; ".join(
        f"{r.value} assignment: {_uav(c.i)} and {_uav(c.j)} come within {c.distance_m:.3f} m "
        f"at {100 * c.s:.0f}% of the move"
        for r, c, _k in attempts
    )
    needed = f"an intermediate formation would need expansion x{best[0]:.2f}" if best else "no expansion can separate them"
    raise MissionError(
        f"separation: {label}: minimum {min_separation_m:g} m violated ({text}); {needed} "
        f"(max_expansion = {max_expansion:g})"
    )
